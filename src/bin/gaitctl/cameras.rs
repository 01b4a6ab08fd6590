//! `gaitctl cameras`: the V4L2 capture devices present, grouped by USB
//! controller, with a warning where a controller is over its isochronous
//! bandwidth (logic in `gaitrig::source::v4l2::list`).

use anyhow::Result;
use clap::Args;
use gaitrig::source::v4l2::list;
use std::path::PathBuf;

/// Options of `gaitctl cameras`.
#[derive(Debug, Args)]
pub struct CamerasArgs {
    /// Where the device nodes are (gait-fakecam's mount point for emulated cameras).
    #[arg(long, default_value = "/dev")]
    dev_root: PathBuf,
    /// Where sysfs is.
    #[arg(long, default_value = "/sys")]
    sys_root: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `gaitctl cameras`.
pub fn run(args: CamerasArgs) -> Result<()> {
    let groups = list::group_by_controller(list::list_cameras(&args.dev_root, &args.sys_root));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&groups)?);
    } else {
        print!("{}", list::render(&groups));
    }
    Ok(())
}
