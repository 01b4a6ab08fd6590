//! UVC controls: names as `v4l2-ctl` spells them, the order they are written
//! in, and the spacing between writes.
//!
//! A control is found by the name the configuration uses (`exposure_time_absolute`),
//! derived from the driver's name exactly as `v4l2-ctl` does: lower case,
//! every run of non-alphanumerics becomes one `_`, trimmed. Automatic-mode
//! switches (`auto_exposure`, `white_balance_automatic`,
//! `focus_automatic_continuous`, ...) are written first, because the manual
//! values they unlock are refused (EACCES) while the camera is in auto mode.
//! Writes are spaced at least [`MIN_CONTROL_SPACING_NS`] apart: some UVC
//! firmwares lock up (and take the bus down) otherwise.
//!
//! ```
//! use gaitrig_capture::v4l2::controls::{v4l2_ctl_name, write_order};
//! assert_eq!(v4l2_ctl_name("Exposure Time, Absolute"), "exposure_time_absolute");
//! let order = write_order(["focus_absolute", "focus_automatic_continuous", "auto_exposure"]);
//! assert_eq!(order, vec!["focus_automatic_continuous", "auto_exposure", "focus_absolute"]);
//! ```

use gaitrig_core::clock::{Clock, MonoNs};

/// Minimum time between two control writes to one camera, ns.
pub const MIN_CONTROL_SPACING_NS: u64 = 50_000_000;

/// The `v4l2-ctl` name of a control from its driver name.
pub fn v4l2_ctl_name(driver_name: &str) -> String {
    let mut out = String::with_capacity(driver_name.len());
    let mut pending_sep = false;
    for ch in driver_name.chars() {
        if ch.is_ascii_alphanumeric() {
            if pending_sep && !out.is_empty() {
                out.push('_');
            }
            pending_sep = false;
            out.push(ch.to_ascii_lowercase());
        } else {
            pending_sep = true;
        }
    }
    out
}

/// Whether a control name is an automatic-mode switch.
pub fn is_auto_switch(name: &str) -> bool {
    name.starts_with("auto_") || name.contains("_auto") || name.contains("automatic")
}

/// The order to write controls in: auto-mode switches first, then the rest,
/// each group in the given order.
pub fn write_order<'a>(names: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
    let all: Vec<&str> = names.into_iter().collect();
    let mut out: Vec<&str> = all.iter().copied().filter(|n| is_auto_switch(n)).collect();
    out.extend(all.iter().copied().filter(|n| !is_auto_switch(n)));
    out
}

/// Spaces writes: [`ControlSpacer::wait`] sleeps (on the passed-in clock)
/// until [`MIN_CONTROL_SPACING_NS`] after the previous write *returned*
/// ([`ControlSpacer::written`]), so that the camera sees its writes at least
/// that far apart however long each one took to reach it.
#[derive(Debug, Default, Clone, Copy)]
pub struct ControlSpacer {
    last: Option<MonoNs>,
}

impl ControlSpacer {
    /// Waits until the next write may go; returns the time it may go at.
    pub fn wait(&self, clock: &dyn Clock) -> MonoNs {
        if let Some(last) = self.last {
            clock.sleep_until(last.add_ns(MIN_CONTROL_SPACING_NS));
        }
        clock.now()
    }

    /// Records that a write has just returned (whether it succeeded or not).
    pub fn written(&mut self, clock: &dyn Clock) {
        self.last = Some(clock.now());
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::clock::MockClock;
    use proptest::prelude::*;

    #[test]
    fn kernel_names_map_to_config_names() {
        for (k, n) in [
            ("White Balance, Automatic", "white_balance_automatic"),
            ("White Balance Temperature", "white_balance_temperature"),
            ("Auto Exposure", "auto_exposure"),
            ("Exposure, Dynamic Framerate", "exposure_dynamic_framerate"),
            ("Focus, Automatic Continuous", "focus_automatic_continuous"),
            ("Focus, Absolute", "focus_absolute"),
            ("Power Line Frequency", "power_line_frequency"),
        ] {
            assert_eq!(v4l2_ctl_name(k), n);
        }
    }

    #[test]
    fn spacer_keeps_writes_50ms_apart() {
        let clock = MockClock::new(MonoNs(1_000), 0);
        let mut s = ControlSpacer::default();
        let a = s.wait(&clock);
        assert_eq!(a, MonoNs(1_000), "the first write goes at once");
        // The write takes 3 ms to return; 10 ms pass before the next one.
        clock.advance(3_000_000);
        s.written(&clock);
        let a_done = clock.now();
        clock.advance(10_000_000);
        let b = s.wait(&clock);
        assert_eq!(b.since(a_done), MIN_CONTROL_SPACING_NS, "spaced from the write's return, not its start");
        s.written(&clock);
        let c = s.wait(&clock);
        assert_eq!(c.since(b), MIN_CONTROL_SPACING_NS);
    }

    proptest! {
        #[test]
        fn names_are_lowercase_underscored(s in "[A-Za-z ,()-]{0,40}") {
            let n = v4l2_ctl_name(&s);
            prop_assert!(!n.starts_with('_') && !n.ends_with('_') && !n.contains("__"));
            prop_assert!(n.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'));
        }

        #[test]
        fn order_is_a_permutation(v in proptest::collection::vec("[a-z_]{1,12}", 0..10)) {
            let names: Vec<&str> = v.iter().map(String::as_str).collect();
            let mut o = write_order(names.iter().copied());
            let mut n = names.clone();
            o.sort();
            n.sort();
            prop_assert_eq!(o, n);
        }
    }
}
