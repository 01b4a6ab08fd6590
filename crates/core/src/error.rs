//! Errors across a boundary: an error keeps its source chain in process;
//! where it must become text (a control-protocol answer, a status field, a
//! log line), [`chain`] formats the whole chain once, outermost first.
//!
//! The project's messages name their source in their own text and put the
//! path last (`"cannot read configuration: {source}: {path}"`); a cause
//! whose text the message so far already holds is therefore not repeated.
//!
//! ```
//! #[derive(Debug, thiserror::Error)]
//! #[error("cannot open the rig file")]
//! struct Outer(#[source] std::io::Error);
//! let e = Outer(std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"));
//! assert_eq!(gaitrig_core::error::chain(&e), "cannot open the rig file: no such file");
//! ```

/// An error and its sources, `: `-separated.
pub fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let t = c.to_string();
        if !s.contains(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cur = c.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("outer: {0}")]
    struct Repeats(#[source] std::io::Error);

    #[derive(Debug, thiserror::Error)]
    #[error("top")]
    struct Top(#[source] Repeats);

    #[derive(Debug, thiserror::Error)]
    #[error("write: {source}: {path}")]
    struct PathLast {
        source: std::io::Error,
        path: String,
    }

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let e = Top(Repeats(std::io::Error::other("disk full")));
        assert_eq!(chain(&e), "top: outer: disk full");
        let e = PathLast { source: std::io::Error::other("disk full"), path: "/x/run.mcap".into() };
        assert_eq!(chain(&e), "write: disk full: /x/run.mcap");
    }
}
