//! `[undistort]` of the rig file: the output chroma and the rig-tick stride
//! of gaitd's real-time undistortion (the capture layer's `undistort` module
//! runs it).
//!
//! ```
//! use gaitrig_core::config::undistort::{OutputChroma, Stride};
//! assert_eq!("420".parse::<OutputChroma>().unwrap(), OutputChroma::S420);
//! assert_eq!("auto".parse::<Stride>().unwrap(), Stride::Auto);
//! assert_eq!("3".parse::<Stride>().unwrap(), Stride::Every(3));
//! ```

use crate::image::Subsampling;

/// Largest stride (one undistorted frameset a second at 60 fps).
pub const MAX_STRIDE: u32 = 60;
/// The chroma subsampling of undistorted images; see the module docs. In
/// the rig file `[undistort] chroma = "420" | "422" | "source"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum OutputChroma {
    /// 4:2:0 (I420, `YU12`): chroma halved in both directions.
    #[default]
    S420,
    /// 4:2:2 (`422P`): chroma halved horizontally.
    S422,
    /// The JPEG's own subsampling.
    Source,
}

impl OutputChroma {
    /// The output subsampling for a JPEG of subsampling `src` (grey stays grey).
    pub fn output_for(self, src: Subsampling) -> Subsampling {
        match (self, src) {
            (_, Subsampling::Gray) => Subsampling::Gray,
            (OutputChroma::S420, _) => Subsampling::S420,
            (OutputChroma::S422, _) => Subsampling::S422,
            (OutputChroma::Source, s) => s,
        }
    }

    /// The rig-file spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            OutputChroma::S420 => "420",
            OutputChroma::S422 => "422",
            OutputChroma::Source => "source",
        }
    }
}

/// An `[undistort] chroma` value that is none of the accepted ones.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("undistort.chroma must be \"420\" (4:2:0), \"422\" (4:2:2) or \"source\" (as the JPEG), got {0:?}")]
pub struct ChromaParseError(pub String);

impl std::str::FromStr for OutputChroma {
    type Err = ChromaParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "420" => Ok(OutputChroma::S420),
            "422" => Ok(OutputChroma::S422),
            "source" => Ok(OutputChroma::Source),
            _ => Err(ChromaParseError(s.to_string())),
        }
    }
}

impl TryFrom<String> for OutputChroma {
    type Error = ChromaParseError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<OutputChroma> for String {
    fn from(c: OutputChroma) -> String {
        c.as_str().to_string()
    }
}

impl std::fmt::Display for OutputChroma {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `[undistort]` of the rig file: how `gaitd` publishes undistorted images.
///
/// ```toml
/// [undistort]
/// chroma = "420"   # "420" (I420, default), "422", or "source" (the JPEG's subsampling)
/// stride = "auto"  # "auto" (default) or N: undistort every N-th rig tick, all cameras alike
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UndistortSection {
    /// Output chroma subsampling.
    #[serde(default)]
    pub chroma: OutputChroma,
    /// Which rig ticks are undistorted ([`Stride`]).
    #[serde(default)]
    pub stride: Stride,
}

/// `[undistort] stride`: every this many rig ticks, the same for every camera, or chosen from the workers' load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "StrideRepr", into = "StrideRepr")]
pub enum Stride {
    /// Chosen from the workers' load.
    #[default]
    Auto,
    /// Every this many ticks (1 to [`MAX_STRIDE`]).
    Every(u32),
}

/// How a stride is written in the rig file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum StrideRepr {
    /// `"auto"`.
    Text(String),
    /// A number of ticks.
    Ticks(i64),
}

/// An `[undistort] stride` that is neither `"auto"` nor a tick count in range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("undistort.stride must be \"auto\" or a whole number of rig ticks from 1 to {MAX_STRIDE}, got {0}")]
pub struct StrideParseError(pub String);

impl std::str::FromStr for Stride {
    type Err = StrideParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "auto" {
            return Ok(Stride::Auto);
        }
        match s.parse::<i64>() {
            Ok(n) => Stride::try_from(StrideRepr::Ticks(n)),
            Err(_) => Err(StrideParseError(format!("{s:?}"))),
        }
    }
}

impl TryFrom<StrideRepr> for Stride {
    type Error = StrideParseError;
    fn try_from(r: StrideRepr) -> Result<Self, Self::Error> {
        match r {
            StrideRepr::Text(s) if s == "auto" => Ok(Stride::Auto),
            StrideRepr::Text(s) => Err(StrideParseError(format!("{s:?}"))),
            StrideRepr::Ticks(n) if (1..=MAX_STRIDE as i64).contains(&n) => Ok(Stride::Every(n as u32)),
            StrideRepr::Ticks(n) => Err(StrideParseError(n.to_string())),
        }
    }
}

impl From<Stride> for StrideRepr {
    fn from(s: Stride) -> StrideRepr {
        match s {
            Stride::Auto => StrideRepr::Text("auto".into()),
            Stride::Every(n) => StrideRepr::Ticks(n as i64),
        }
    }
}

impl std::fmt::Display for Stride {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stride::Auto => f.write_str("auto"),
            Stride::Every(n) => write!(f, "{n}"),
        }
    }
}
