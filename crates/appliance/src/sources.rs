//! The cameras of a rig configuration: the composition root chooses the
//! [`FrameSource`] implementation (synthetic, replay or V4L2) from `[rig]
//! source`, so that the daemon itself knows only the trait.

use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::trigger::FlashSection;
use gaitrig_core::config::{RigConfig, SourceKind};
use gaitrig_core::flash::FlashLed;
use gaitrig_core::source::FrameSource;
use std::sync::Arc;

/// The cameras of a configuration could not be prepared.
#[derive(Debug, thiserror::Error)]
pub enum SourcesError {
    /// The synthetic rig (its render cache or actor).
    #[error("cannot prepare the synthetic cameras")]
    Synthetic(#[source] gaitrig_sim::synthetic::SyntheticError),
    /// The recording a replay rig plays.
    #[error("cannot prepare the replayed cameras")]
    Replay(#[source] gaitrig_core::source::SourceError),
}

/// Makes the cameras of a configuration.
pub fn make_sources(config: &RigConfig, clock: &SharedClock) -> Result<Vec<Box<dyn FrameSource>>, SourcesError> {
    make_sources_with_flash(config, clock, None)
}

/// Makes the cameras of a configuration; synthetic cameras see the sync
/// flash LED of the simulated trigger box, when there is one.
pub fn make_sources_with_flash(
    config: &RigConfig,
    clock: &SharedClock,
    flash: Option<(&Arc<FlashLed>, &FlashSection)>,
) -> Result<Vec<Box<dyn FrameSource>>, SourcesError> {
    match config.rig.source {
        SourceKind::Synthetic => gaitrig_sim::synthetic::SyntheticRig::prepare(config, clock.clone())
            .map(|mut rig| {
                if let Some((led, section)) = flash {
                    rig.attach_flash(config, led, section);
                }
                rig.into_sources()
            })
            .map_err(SourcesError::Synthetic),
        SourceKind::Replay => {
            gaitrig_record::replay::sources_for_config(config, clock.clone()).map_err(SourcesError::Replay)
        }
        SourceKind::V4l2 => Ok(gaitrig_capture::v4l2::rig_sources(config, clock)),
    }
}
