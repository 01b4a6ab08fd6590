//! gaitui, the operator's screen: a web page served by its own process with
//! the seven cameras' live previews, each camera's health, and start, stop,
//! record and phase alignment.
//!
//! It owns the screen and nothing else: it talks to gaitd through the
//! control protocol with the same rights as `gaitctl` ([`gaitd`]), reads the
//! frames gaitd publishes over iceoryx2 without ever making capture wait
//! ([`preview`]), and computes what the page shows as a pure function of
//! what it read ([`view`]). Who may look and who may act is [`auth`]; the
//! HTTP side, its limits and the live feed are [`server`]; overlays over the
//! previews (calibration boards, 2D keypoints) come through [`overlay`].
//! Every asset of the page is built into the binary: nothing is fetched
//! from the internet.
//!
//! Layer: above `gaitrig-core` and `gaitrig-capture` only. It may not
//! import the recording (it reads the recorder's status through serde), the
//! composition root, the simulation, calibration with OpenCV, pose, the gait
//! analysis or the stage.
//!
//! ```no_run
//! use gaitrig_ui::server::{Server, UiConfig};
//! use gaitrig_ui::settings::Settings;
//! use gaitrig_core::clock::SystemClock;
//! use std::sync::Arc;
//! let cfg = UiConfig {
//!     settings: Settings::default(),
//!     socket: "/run/gaitrig/gaitd.sock".into(),
//!     rig_config: "/etc/gaitrig/rig.toml".into(),
//!     calibration: None,
//! };
//! let server = Server::start(cfg, Arc::new(SystemClock))?;
//! println!("http://{}/", server.addr());
//! server.run_until_signal()?;
//! # Ok::<(), gaitrig_ui::server::UiError>(())
//! ```

pub mod auth;
pub mod gaitd;
pub mod jpeg;
pub mod overlay;
pub mod preview;
pub mod server;
pub mod settings;
pub mod view;
