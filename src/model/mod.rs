//! The paper's signal model (§2.2, Eq. 11–16; model-spec §2, §3, §7, §8): an
//! accelerometer on the drive's case, simulated from the shaft's motion.
//!
//! Data flow, one module per step:
//!
//! 1. [`profile`] — the input shaft's speed profile and its exact angle θ(t).
//! 2. [`skeleton`] — the events of every family at their exact shaft angles
//!    (from [`crate::drive::orders`]), found on the sampled θ(t_i); coincident events sum;
//!    sub-sample timing rules (a)–(d).
//! 3. [`weights`] — each event weighted by a force of the internal loads
//!    ([`crate::drive::loads`]): the paper's simplified §4.1 weights, or the full §3
//!    loads at the crank angle of each event.
//! 4. [`kernel`] — the SDOF acceleration kernel of Eq. 15, with Eq. 16's sign corrected.
//! 5. [`convolve`] — Eq. 14 by FFT overlap-add; [`simulator`] — the one-shot simulation,
//!    the exact streaming recursion, several faults with onset and severity, and seeded
//!    white Gaussian noise at a given SNR.
//! 6. [`identify`] — the inverse: the SDOF parameters {f_n, ζ, k} fitted between the
//!    skeleton of a measured angle and the measured vibration (model-spec §6).
//! 7. [`torque`] — the input torque of a drive under a constant output load, at its
//!    instantaneous efficiency (Eq. 34), with friction that may rise over time.
//! 8. [`scenario`] — scenario files (`configs/scenarios/*.toml`), validated into a
//!    [`SimConfig`].
//!
//! Conventions: time in s, t_i = i/f_s (0-based); angles in rad of the input shaft
//! (internally revolutions); order = events per input revolution; forces in N;
//! acceleration in *model units* (Eq. 14 has no Δt factor and k is only a scale, so the
//! numbers are those of the paper's model, not m/s² of a real sensor). Spectral
//! amplitudes quoted in tests are single-sided peak amplitudes 2|Y_k|/n.
//!
//! Departures from the paper (model-spec §8): Eq. 16's C is −2ζ (§8.6; the printed +2ζ
//! is [`kernel::KernelSign::Paper`]); t_i = (i−1)/f_s rather than 1/f_s (§8.8);
//! coincident events add (§8.16); the SNR is a mean-square power ratio (§8.17); the
//! fault kinematics are the corrected ones unless the paper's print is asked for
//! (§8.2–8.5). Eq. 15 lacks the δ term of h'' (§8.7); it is kept, with the δ term as an
//! option.
//!
//! No I/O here: files are read by the caller and handed in as text.

pub mod convolve;
pub mod identify;
pub mod kernel;
pub mod moves;
pub mod profile;
pub mod scenario;
pub mod simulator;
pub mod skeleton;
pub mod torque;
pub mod weights;

pub use kernel::{KernelSign, Sdof};
pub use profile::{MotionProfile, PiecewiseLinear};
pub use scenario::{Scenario, ScenarioError};
pub use simulator::{
    Engine, Families, FaultSpec, InvalidValue, SimConfig, Simulation, Simulator, simulate,
};
pub use skeleton::EventTiming;
pub use weights::LoadWeighting;
