//! The camera-selection sweep on a real reconstructor: each candidate camera
//! of [`gaitrig_sim::grid`] sees the digital actor at each keyframe
//! ([`view`]), a single-view reconstructor turns the image into a body
//! (BlazePose's 3D world landmarks, or an external mesh reconstructor
//! through the `[ara]` recipe), and the reconstruction is scored against the
//! actor's truth ([`score`] for keypoints, [`mesh_score`] for meshes by
//! C2C). The scores make the same matrices (`scores.csv`, per-leg files,
//! `events.csv`, heatmaps) that `gaitstage select` reads.
//!
//! The views are [`gaitrig_exec`] jobs ([`sweep`]): run on this machine's
//! cores or as a Slurm job array, resumable view by view.
//!
//! ```
//! use gaitrig_sweep::sweep::{Manifest, Reconstructor};
//! let m = Manifest::full(Reconstructor::Blazepose { workers: 2 });
//! assert_eq!(m.views(), 168 * 30);
//! assert_eq!(m.view(31), (1, 1));
//! ```
//!
//! Layer: imports core, mesh, select, sim, gait (the ARA recipe), pose (the
//! BlazePose pool) and exec. It may not import the capture layer, the
//! appliance or the stage.

pub mod mesh_score;
pub mod score;
pub mod sweep;
pub mod view;
