//! The drive: geometry, ratios, characteristic orders, internal loads and efficiency
//! (paper §1–3; model-spec §1, §2, §4, §5).
//!
//! * [`geometry`]: [`DriveGeometry`], read from `configs/drives/*.toml`, with the
//!   reduction ratio `i = Z_L/(Z_HP − Z_L)` and the signed speed ratio `−1/i`.
//!   The paper's τ means three different things (model-spec §8.1); the code never
//!   uses a bare τ.
//! * [`orders`]: the event families (rotation, mesh, housing-pin, disc-lobe and
//!   output-roller faults), their angular spacing per disc and their orders, in the
//!   corrected kinematics (default) or the paper's printed form.
//! * [`families`]: each family's comb and envelope harmonics, with the harmonics it
//!   shares with another family left out, and the families a block length cannot
//!   resolve or no spectrum can tell apart.
//! * [`loads`]: pin, roller and crank forces on every disc at a crank angle (Eq. 20–32),
//!   corrected (default) or as printed.
//! * [`efficiency`]: the five friction losses of Eq. 33 and the instantaneous and
//!   overall efficiency (Eq. 34–35).

pub mod efficiency;
pub mod families;
pub mod geometry;
pub mod loads;
pub mod orders;

pub use geometry::{DriveError, DriveGeometry};
pub use orders::{EventFamily, EventTrain, FaultKind, FaultKinematics, RollerDefect};
