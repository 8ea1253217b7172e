//! The names a run's files give its arms and the ends of escalation segments:
//! the cell table's `arm` column, log file names and a log's `segment_ends` codes.

use serde::{Deserialize, Serialize};

/// One arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum ArmKind {
    /// Weak only (the floor).
    A,
    /// The gate (the method).
    B,
    /// Budget-matched blind: B's fire count per cell, B's timing distribution.
    C,
    /// Random trigger at B's pooled fire rate per eligible boundary.
    D,
    /// Strong the whole episode (the ceiling).
    #[serde(rename = "always_strong")]
    AlwaysStrong,
    /// Same gate; a fire rolls back and the weak policy replans.
    #[serde(rename = "helm")]
    Helm,
    /// Same gate; a fire halts the episode.
    #[serde(rename = "safe")]
    Safe,
    /// B with the second strong policy as the target.
    #[serde(rename = "second_strong")]
    SecondStrong,
    /// B with the probe's information removed: the same gate, thresholds,
    /// hold law and cap, fed the score trace of another cell's weak-only
    /// episode (a keyed permutation within the task).
    #[serde(rename = "placebo")]
    Placebo,
}

impl ArmKind {
    /// Every arm, in the order the cell table lists them.
    pub const ALL: [ArmKind; 9] = [
        ArmKind::A,
        ArmKind::B,
        ArmKind::C,
        ArmKind::D,
        ArmKind::AlwaysStrong,
        ArmKind::Helm,
        ArmKind::Safe,
        ArmKind::SecondStrong,
        ArmKind::Placebo,
    ];

    /// The name used in the cell table and file names.
    pub fn as_str(self) -> &'static str {
        match self {
            ArmKind::A => "A",
            ArmKind::B => "B",
            ArmKind::C => "C",
            ArmKind::D => "D",
            ArmKind::AlwaysStrong => "always_strong",
            ArmKind::Helm => "helm",
            ArmKind::Safe => "safe",
            ArmKind::SecondStrong => "second_strong",
            ArmKind::Placebo => "placebo",
        }
    }

    /// Parses a cell-table name.
    pub fn parse(s: &str) -> Option<ArmKind> {
        ArmKind::ALL.into_iter().find(|a| a.as_str() == s)
    }

    /// Whether the arm runs before the reduction over B (stage 1) or after it (stage 2).
    pub fn stage(self) -> u8 {
        match self {
            ArmKind::C | ArmKind::D | ArmKind::Helm | ArmKind::Placebo => 2,
            _ => 1,
        }
    }

    /// Whether the arm runs the gate (and pays for its probe); the placebo's
    /// gate reads another cell's scores, but runs all the same.
    pub fn gated(self) -> bool {
        matches!(
            self,
            ArmKind::B | ArmKind::Helm | ArmKind::Safe | ArmKind::SecondStrong | ArmKind::Placebo
        )
    }
}

/// How one escalation segment ended (design §4, arm D).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentEnd {
    /// The arm returned to the weak policy: the segment's length is its hold.
    Returned,
    /// Cut short: the episode succeeded while strong.
    Success,
    /// Cut short: the episode reached `T` while strong.
    Horizon,
    /// Cut short: a terminal failure ended the episode while strong.
    Failure,
}

impl SegmentEnd {
    /// Every end, in code order.
    pub const ALL: [SegmentEnd; 4] = [
        SegmentEnd::Returned,
        SegmentEnd::Success,
        SegmentEnd::Horizon,
        SegmentEnd::Failure,
    ];

    /// The code stored in a log's `segment_ends` array.
    pub fn code(self) -> i32 {
        match self {
            SegmentEnd::Returned => 0,
            SegmentEnd::Success => 1,
            SegmentEnd::Horizon => 2,
            SegmentEnd::Failure => 3,
        }
    }

    /// The end of a stored code.
    pub fn from_code(code: i32) -> Option<SegmentEnd> {
        SegmentEnd::ALL.into_iter().find(|e| e.code() == code)
    }

    /// `returned`, `success`, `horizon` or `failure`.
    pub fn as_str(self) -> &'static str {
        match self {
            SegmentEnd::Returned => "returned",
            SegmentEnd::Success => "success",
            SegmentEnd::Horizon => "horizon",
            SegmentEnd::Failure => "failure",
        }
    }

    /// Whether the episode's end cut the segment short: its length is then
    /// only a lower bound on how long the arm would have stayed strong.
    pub fn cut_short(self) -> bool {
        self != SegmentEnd::Returned
    }
}
