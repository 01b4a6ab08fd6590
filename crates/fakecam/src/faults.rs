//! Faults injected into running emulated cameras, and the command language of
//! the emulator's `control` file.
//!
//! One command per line: `<camera> <fault> [argument]`, where `<camera>` is
//! the node's index (`0`), its serial (`FC0001`) or `all`:
//!
//! | command | effect |
//! |---|---|
//! | `unplug` | the device disappears (ENODEV on open handles, node and links vanish) |
//! | `replug` | it comes back under a new `/dev/videoN`, same by-id/by-path links |
//! | `drop N` | the next N frames are lost in the "driver" (sequence numbers skip) |
//! | `corrupt N` | the next N frames carry a damaged JPEG |
//! | `error N` | the next N buffers are flagged `V4L2_BUF_FLAG_ERROR` |
//! | `enospc on\|off\|once` | STREAMON fails with ENOSPC (USB bandwidth) |
//! | `jitter US` | timestamps jitter by up to ±US microseconds (0 = off) |
//! | `adjust WxH@FPS` / `adjust off` | the driver grants this mode whatever is asked |
//! | `silence on\|off` | the camera stops delivering frames, with no error |
//!
//! ```
//! use gaitrig_fakecam::faults::{parse_command, Command, Fault, Target};
//! let c = parse_command("2 drop 5").unwrap();
//! assert_eq!(c, Command { target: Target::Index(2), fault: Fault::Drop(5) });
//! assert!(parse_command("2 explode").is_err());
//! ```

/// Which cameras a command is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// Node index.
    Index(usize),
    /// USB serial.
    Serial(String),
    /// Every node.
    All,
}

/// A fault to inject.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// Unplug the camera.
    Unplug,
    /// Plug it back in.
    Replug,
    /// Lose the next N frames.
    Drop(u32),
    /// Corrupt the next N frames' JPEG.
    Corrupt(u32),
    /// Flag the next N buffers ERROR.
    Error(u32),
    /// STREAMON fails with ENOSPC: always (`Some(false)`... see [`Enospc`]).
    Enospc(Enospc),
    /// Timestamp jitter amplitude, µs.
    Jitter(u32),
    /// Grant this mode (width, height, fps) whatever is requested; `None` turns it off.
    Adjust(Option<(u32, u32, u32)>),
    /// Stop (true) or resume (false) delivering frames.
    Silence(bool),
}

/// The ENOSPC-at-STREAMON setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Enospc {
    /// STREAMON works.
    #[default]
    Off,
    /// Every STREAMON fails.
    On,
    /// The next STREAMON fails.
    Once,
}

/// A parsed control-file command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Command {
    /// Which cameras.
    pub target: Target,
    /// What to do.
    pub fault: Fault,
}

/// A command that could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("fakecam control: {reason} in command {line:?}")]
pub struct CommandError {
    /// The line.
    pub line: String,
    /// What is wrong.
    pub reason: String,
}

fn count(arg: Option<&str>, line: &str) -> Result<u32, CommandError> {
    match arg {
        None => Ok(1),
        Some(a) => a
            .parse::<u32>()
            .map_err(|_| CommandError { line: line.to_string(), reason: format!("{a:?} is not a count") }),
    }
}

fn on_off(arg: Option<&str>, line: &str) -> Result<bool, CommandError> {
    match arg {
        Some("on") | None => Ok(true),
        Some("off") => Ok(false),
        Some(a) => Err(CommandError { line: line.to_string(), reason: format!("{a:?} is not on/off") }),
    }
}

/// Parses `WxH@FPS`.
pub fn parse_mode(s: &str) -> Option<(u32, u32, u32)> {
    let (wh, fps) = s.split_once('@')?;
    let (w, h) = wh.split_once('x')?;
    Some((w.parse().ok()?, h.parse().ok()?, fps.parse().ok()?))
}

/// Parses one command line (see the module docs).
pub fn parse_command(line: &str) -> Result<Command, CommandError> {
    let err = |reason: String| CommandError { line: line.to_string(), reason };
    let mut it = line.split_whitespace();
    let target = match it.next() {
        None => return Err(err("empty command".into())),
        Some("all") => Target::All,
        Some(t) => match t.parse::<usize>() {
            Ok(i) => Target::Index(i),
            Err(_) => Target::Serial(t.to_string()),
        },
    };
    let verb = it.next().ok_or_else(|| err("missing fault".into()))?;
    let a = it.next();
    if let Some(extra) = it.next() {
        return Err(err(format!("unexpected {extra:?}")));
    }
    let fault = match verb {
        "unplug" => Fault::Unplug,
        "replug" => Fault::Replug,
        "drop" => Fault::Drop(count(a, line)?),
        "corrupt" => Fault::Corrupt(count(a, line)?),
        "error" => Fault::Error(count(a, line)?),
        "enospc" => Fault::Enospc(match a {
            Some("on") | None => Enospc::On,
            Some("off") => Enospc::Off,
            Some("once") => Enospc::Once,
            Some(x) => return Err(err(format!("{x:?} is not on/off/once"))),
        }),
        "jitter" => Fault::Jitter(count(a, line)?),
        "adjust" => match a {
            Some("off") => Fault::Adjust(None),
            Some(m) => Fault::Adjust(Some(parse_mode(m).ok_or_else(|| err(format!("{m:?} is not WxH@FPS")))?)),
            None => return Err(err("adjust needs WxH@FPS or off".into())),
        },
        "silence" => Fault::Silence(on_off(a, line)?),
        v => return Err(err(format!("unknown fault {v:?}"))),
    };
    Ok(Command { target, fault })
}

/// The faults armed on one node.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Faults {
    /// Frames still to drop.
    pub drop: u32,
    /// Frames still to corrupt.
    pub corrupt: u32,
    /// Buffers still to flag ERROR.
    pub error: u32,
    /// ENOSPC at STREAMON.
    pub enospc: Enospc,
    /// Jitter amplitude, µs.
    pub jitter_us: u32,
    /// Forced mode.
    pub adjust: Option<(u32, u32, u32)>,
    /// No frames delivered.
    pub silent: bool,
}

fn take(n: &mut u32) -> bool {
    if *n > 0 {
        *n -= 1;
        true
    } else {
        false
    }
}

impl Faults {
    /// Applies a per-frame or per-call fault (not unplug/replug, which the filesystem handles).
    pub fn apply(&mut self, f: &Fault) {
        match f {
            Fault::Drop(n) => self.drop += n,
            Fault::Corrupt(n) => self.corrupt += n,
            Fault::Error(n) => self.error += n,
            Fault::Enospc(e) => self.enospc = *e,
            Fault::Jitter(us) => self.jitter_us = *us,
            Fault::Adjust(m) => self.adjust = *m,
            Fault::Silence(s) => self.silent = *s,
            Fault::Unplug | Fault::Replug => {}
        }
    }
    /// Consumes one pending drop.
    pub fn take_drop(&mut self) -> bool {
        take(&mut self.drop)
    }
    /// Consumes one pending corruption.
    pub fn take_corrupt(&mut self) -> bool {
        take(&mut self.corrupt)
    }
    /// Consumes one pending ERROR flag.
    pub fn take_error(&mut self) -> bool {
        take(&mut self.error)
    }
    /// Whether this STREAMON fails with ENOSPC (consumes a `once`).
    pub fn take_enospc(&mut self) -> bool {
        match self.enospc {
            Enospc::Off => false,
            Enospc::On => true,
            Enospc::Once => {
                self.enospc = Enospc::Off;
                true
            }
        }
    }
}

/// Damages a JPEG the way a broken USB transfer does: the tail (with the EOI
/// marker) is cut off and the entropy-coded data in the middle is overwritten.
pub fn corrupt_jpeg(data: &mut Vec<u8>) {
    let n = data.len();
    let keep = (n / 2).max(4).min(n);
    data.truncate(keep);
    let start = keep / 4;
    for (i, b) in data.iter_mut().enumerate().skip(start) {
        *b = (i as u8).wrapping_mul(31) | 0x01;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn commands_parse() {
        assert_eq!(parse_command("all unplug").unwrap().target, Target::All);
        assert_eq!(parse_command("FC0003 enospc once").unwrap().fault, Fault::Enospc(Enospc::Once));
        assert_eq!(parse_command("0 adjust 640x480@30").unwrap().fault, Fault::Adjust(Some((640, 480, 30))));
        assert_eq!(parse_command("0 corrupt").unwrap().fault, Fault::Corrupt(1));
        assert!(parse_command("0 drop x").unwrap_err().to_string().contains("\"x\" is not a count"));
        assert!(parse_command("0 drop 1 2").is_err());
        assert!(parse_command("").is_err());
    }

    #[test]
    fn faults_are_consumed() {
        let mut f = Faults::default();
        f.apply(&Fault::Drop(2));
        f.apply(&Fault::Enospc(Enospc::Once));
        assert!(f.take_drop() && f.take_drop() && !f.take_drop());
        assert!(f.take_enospc() && !f.take_enospc());
    }

    proptest! {
        #[test]
        fn parse_never_panics(s in ".{0,40}") {
            let _ = parse_command(&s);
        }

        #[test]
        fn corrupt_removes_the_end_marker(len in 8usize..5000) {
            let mut d = vec![0u8; len];
            d[0] = 0xFF; d[1] = 0xD8;
            d[len - 2] = 0xFF; d[len - 1] = 0xD9;
            corrupt_jpeg(&mut d);
            prop_assert!(d.len() < len);
            prop_assert!(!d.ends_with(&[0xFF, 0xD9]));
        }
    }
}
