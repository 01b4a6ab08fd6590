//! The 3D exports of `gaitstage run` (`report/trial.glb`, `report/index.html`,
//! `analysis.mcap`): thin wiring around [`gaitrig::viz`]. The cameras come
//! from the rig configuration with the calibration file or the recording's
//! calibrations (the synthetic rig's own lens model when neither has one),
//! the time base from the recording's frames of the stage's framesets.

use std::path::Path;

use anyhow::{Context, Result};
use gaitrig::config::{RigConfig, SourceKind};
use gaitrig::record::reader::Recording;
use gaitrig::stage::input;
use gaitrig::viz::cameras::{recorded_calibrations, view_cameras};
use gaitrig::viz::clock::{RecordingStamps, TrialClock};
use gaitrig::viz::overlay::Keypoints2dSource;
use gaitrig::viz::{ExportInputs, ExportOptions, ExportSummary};

/// Writes the 3D exports of the stage output directory `out`.
pub fn export(
    out: &Path,
    recording: Option<&Recording>,
    rig: Option<&RigConfig>,
    calibration: Option<&Path>,
) -> Result<ExportSummary> {
    let cal = calibration.map(gaitrig::calib::store::load).transpose()?;
    let (recorded, clock) = match recording {
        Some(rec) => {
            let index = rec.index()?;
            let mut stamps = RecordingStamps::new(rec, &index);
            input::from_recording(rec, &mut |(tick, images)| {
                stamps.frameset(tick, images);
                Ok(())
            })?;
            (recorded_calibrations(rec, &index), stamps.finish())
        }
        None => (
            Vec::new(),
            TrialClock::from_trial(rig.map(|r| r.cameras.iter().map(|c| c.id.clone()).collect()).unwrap_or_default()),
        ),
    };
    let (cameras, notes) = match rig {
        Some(r) => view_cameras(r, cal.as_ref(), &recorded, |c| {
            (r.rig.source == SourceKind::Synthetic).then(|| gaitrig::source::synthetic::camera_model(r, c))
        }),
        None => (Vec::new(), vec!["no rig configuration: no cameras in the 3D views".into()]),
    };
    for n in &notes {
        eprintln!("warning: {n}");
    }
    let inputs =
        ExportInputs { stage_dir: out, cameras: &cameras, clock: &clock, keypoints2d: Keypoints2dSource::Projected };
    let done = gaitrig::viz::export(&inputs, &ExportOptions::default())
        .with_context(|| format!("writing the 3D exports of {}", out.display()))?;
    println!(
        "3D: {} ({:.1} MB, {} cameras, {} of {} keyframe meshes, {} footprints), {}; {} ({:.1} MB: {} scene updates, {} camera poses, {} image annotations of {} 2D keypoints{})",
        done.glb.display(),
        done.glb_bytes as f64 / 1e6,
        cameras.len(),
        done.meshes.chosen,
        done.meshes.available,
        done.footprints,
        done.page.display(),
        done.mcap.display(),
        done.mcap_bytes as f64 / 1e6,
        done.mcap_messages.scene_updates,
        done.mcap_messages.frame_transforms,
        done.mcap_messages.image_annotations,
        done.mcap_messages.keypoints2d,
        if done.mcap_messages.recording_time { ", on the recording's times" } else { "" },
    );
    Ok(done)
}
