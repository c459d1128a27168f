//! Which RAPID instructions take robtargets, and where their tool is.
//!
//! Arguments are counted among the *positional* ones only: optional
//! arguments written `\Name` or `\Name:=value` (`\Conc`, `\ID`, `\T`,
//! `\Weave`, `\WObj`, …) are not counted, so `MoveL \Conc, p10 \ID:=1, v100,
//! z10, tool0 \WObj:=wobj1` has positional arguments `p10, v100, z10, tool0`.
//!
//! Layouts (positional):
//! - `MoveL/MoveJ ToPoint, Speed, Zone, Tool` — tool is the last one; the
//!   `*DO`, `*AO`, `*GO` variants add `Signal, Value` after the tool and the
//!   `*Sync` variants add `ProcName`.
//! - `MoveC CirPoint, ToPoint, Speed, Zone, Tool` (two targets).
//! - `TriggL/TriggJ ToPoint, Speed, Trigg1, Zone, Tool`, `TriggC` with a
//!   circle point first; `TriggLIOs/TriggJIOs` likewise with the tool last.
//! - `ArcL/ArcLStart/ArcLEnd ToPoint, Speed, Seam, Weld, Zone, Tool` and
//!   `ArcC…` with a circle point; `CapL/CapC`, `SpotL/SpotJ`, `PaintL/PaintC`:
//!   the tool is the last positional argument.
//! - `SearchL Signal, SearchPoint, ToPoint, Speed, Tool` (no zone):
//!   `SearchPoint` is a robtarget *written* by the search (reported as a
//!   run-time change), `ToPoint` is the programmed end of the search;
//!   `SearchC Signal, SearchPoint, CirPoint, ToPoint, Speed, Tool`.
//! - `PDispOn ProgPoint, Tool` uses a robtarget as displacement reference.
//! - `MoveAbsJ ToJointPos, Speed, Zone, Tool` and `MoveExtJ` take jointtargets.

use super::model::TargetRole;

/// Where the tool argument sits among the positional arguments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToolPosition {
    /// At this 0-based positional index.
    Index(usize),
    /// The last positional argument.
    Last,
    /// The instruction has no tool argument.
    None,
}

/// Argument layout of an instruction that takes targets.
#[derive(Debug, Clone, Copy)]
pub struct InstructionLayout {
    /// Canonical name.
    pub name: &'static str,
    /// (positional index, role) of each target argument.
    pub targets: &'static [(usize, TargetRole)],
    /// Where the tool is.
    pub tool: ToolPosition,
}

use TargetRole::{
    CirPoint as C, DisplacementPoint as D, JointTarget as J, SearchPoint as S, ToPoint as T,
};
use ToolPosition::{Index, Last};

const LIN: &[(usize, TargetRole)] = &[(0, T)];
const CIRC: &[(usize, TargetRole)] = &[(0, C), (1, T)];

const fn l(
    name: &'static str,
    targets: &'static [(usize, TargetRole)],
    tool: ToolPosition,
) -> InstructionLayout {
    InstructionLayout {
        name,
        targets,
        tool,
    }
}

/// Every instruction rapidfix recognises as taking robtargets or jointtargets.
pub const INSTRUCTIONS: &[InstructionLayout] = &[
    l("MoveL", LIN, Last),
    l("MoveJ", LIN, Last),
    l("MoveC", CIRC, Last),
    l("MoveLDO", LIN, Index(3)),
    l("MoveJDO", LIN, Index(3)),
    l("MoveCDO", CIRC, Index(4)),
    l("MoveLAO", LIN, Index(3)),
    l("MoveJAO", LIN, Index(3)),
    l("MoveCAO", CIRC, Index(4)),
    l("MoveLGO", LIN, Index(3)),
    l("MoveJGO", LIN, Index(3)),
    l("MoveCGO", CIRC, Index(4)),
    l("MoveLSync", LIN, Index(3)),
    l("MoveJSync", LIN, Index(3)),
    l("MoveCSync", CIRC, Index(4)),
    l("TriggL", LIN, Last),
    l("TriggJ", LIN, Last),
    l("TriggC", CIRC, Last),
    l("TriggLIOs", LIN, Last),
    l("TriggJIOs", LIN, Last),
    l("ArcL", LIN, Last),
    l("ArcLStart", LIN, Last),
    l("ArcLEnd", LIN, Last),
    l("ArcL1", LIN, Last),
    l("ArcL2", LIN, Last),
    l("ArcC", CIRC, Last),
    l("ArcCStart", CIRC, Last),
    l("ArcCEnd", CIRC, Last),
    l("ArcC1", CIRC, Last),
    l("ArcC2", CIRC, Last),
    l("CapL", LIN, Last),
    l("CapC", CIRC, Last),
    l("SpotL", LIN, Last),
    l("SpotJ", LIN, Last),
    l("PaintL", LIN, Last),
    l("PaintC", CIRC, Last),
    l("SearchL", &[(1, S), (2, T)], Last),
    l("SearchC", &[(1, S), (2, C), (3, T)], Last),
    l("PDispOn", &[(0, D)], Last),
    l("MoveAbsJ", &[(0, J)], Last),
    l("MoveExtJ", &[(0, J)], ToolPosition::None),
];

/// Instructions that displace every following move at run time.
pub const DISPLACEMENTS: &[&str] = &["PDispOn", "PDispSet", "EOffsOn", "EOffsSet"];

/// Functions whose result is a robtarget derived at run time.
pub const RUNTIME_FUNCTIONS: &[&str] =
    &["Offs", "RelTool", "CRobT", "CalcRobT", "PoseMult", "MirPos"];

/// Looks up an instruction by name (case-insensitive).
pub fn layout(name: &[u8]) -> Option<&'static InstructionLayout> {
    INSTRUCTIONS
        .iter()
        .find(|l| super::extract::eq_caseless(name, l.name.as_bytes()))
}

impl InstructionLayout {
    /// Positional index of the tool given the number of positional arguments.
    pub fn tool_index(&self, positional: usize) -> Option<usize> {
        match self.tool {
            ToolPosition::Index(i) => (i < positional).then_some(i),
            ToolPosition::Last => positional.checked_sub(1),
            ToolPosition::None => None,
        }
        .filter(|i| !self.targets.iter().any(|(t, _)| t == i))
    }
}
