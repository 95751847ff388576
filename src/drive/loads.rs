//! Internal loads of a cycloidal drive (paper §3.1–3.2, Eq. 20–32; model-spec §4).
//!
//! For one disc at one crank angle, under a constant input torque `M_in` and the
//! paper's hypotheses (perfect geometry, rigid bodies, no friction, no weight), this
//! computes the forces between the disc and every housing pin (`P`), between the disc
//! and every output roller (`Q`), and the crank (eccentric-bearing) reaction `R`.
//!
//! # Conventions
//!
//! * Forces in N (magnitudes, compressive ≥ 0), torques in N·m, lengths in m, angles
//!   in rad. Everything is static: no RMS, no peak, no time.
//! * The input torque is shared equally by the `Z_D` discs. Disc `l` (0-based; the
//!   paper's disc `l + 1`) has its eccentricity at `ε_l = φ + l·2π/Z_D` from the
//!   housing x axis, φ being the crank (input-shaft) angle. [`eccentricity_angle_rad`]
//!   returns it.
//! * Pin `k` sits in the housing at `k·2π/Z_HP` ([`PinForce::angle_rad`]); relative to
//!   disc `l`'s eccentricity it is at `θ_k = k·2π/Z_HP − ε_l` (wrapped to (−π, π]).
//! * Output roller `j` sits at `j·2π/Z_OR − φ/i` in the housing (the output flange
//!   turns at −1/i); relative to the eccentricity of disc `l` that is
//!   `j·2π/Z_OR − φ·(1 + 1/i) − l·2π/Z_D`. Its arm about the disc centre B1 is
//!   `b_j = r_OR·sin(that angle)` ([`RollerForce::arm_m`], signed).
//! * In the frame of the disc's eccentricity (x from the housing centre O through the
//!   disc centre B1), the pin force on the disc is `−P·(cos α, sin α)`, α being the
//!   direction of the line from the pole C1 to the pin centre; the roller force on the
//!   disc is `−Q·x̂`; the crank reaction on the disc is `R = (ΣP cos α + ΣQ, ΣP sin α)`
//!   and `β = atan2(R_y, R_x)` (paper Eq. 20–21, 26). [`CrankReaction`] is given in
//!   this frame.
//!
//! # Equations
//!
//! * Loaded pins: `0 < θ_k < π/2` (open: the pins on the eccentricity ray and at 90°
//!   carry nothing), 14 or 15 of the FCA 25's 60 pins.
//! * Eq. 28: `P_k = M_in·sin α_k / (Z_D·e·Σ sin²α)`, so that `e·ΣP sin α = M_in/Z_D`.
//! * Eq. 29 (corrected): `α_k = atan2(h·sin θ_k, h·cos θ_k − r_C)` with the pole C1 at
//!   `r_C = e·Z_HP/(Z_HP − Z_L)` from O.
//! * Eq. 30–32 (corrected): loaded rollers have `b_j > 0`;
//!   `Q_j = (M_in/Z_D)·i·b_j / Σ b²`, so that `ΣQ·b = i·M_in/Z_D`, the disc's share of
//!   the output torque.
//!
//! # Where this departs from the paper (model-spec §8), and [`LoadForm::Paper`]
//!
//! * §8.10: Eq. 29 repeats `h·cos θ` where `h·sin θ` belongs, and puts C1 at
//!   `e·Z_L/2` from O — but `e·Z_L/2` is B1C1, measured from B1. The pole is at
//!   `r_C = e·Z_HP/d` from O (30 mm, not 29 mm, for Table 1).
//! * §8.11: Eq. 30/32 use the factor `Z_L/2 − 1` (28) where moments about B1 give
//!   `B1C1/e = Z_L/d = i` (29). With 28 the frictionless output torque would be
//!   28·M_in and power would not balance.
//! * §8.12: β is never given; it follows from the force balance above.
//! * §8.13: the paper does not say what happens under negative torque. The loaded
//!   zone is mirrored about the eccentricity ray (`−π/2 < θ < 0`, `b_j < 0`); forces
//!   stay compressive and the torque balances keep their signs. Zero torque gives zero
//!   forces.
//! * [`LoadForm::Paper`] keeps the printed pole distance `e·Z_L/2` and the factor
//!   `Z_L/2 − 1`, and only fixes the obvious cos→sin typo of Eq. 29: taken literally,
//!   Eq. 29 gives α ≈ 63° for the pin next to the eccentricity ray and α = 180° at
//!   θ = 90°, the reverse of the paper's own Figure 6. This is the "paper" column of
//!   model-spec §4.
//!
//! Pins or rollers exactly on a zone boundary are decided in *pitch units* with a
//! tolerance of 1e-9 pitch, so that φ = 0, 6°, 12°, … give the same 14 pins instead
//! of flipping with floating-point noise. On a degenerate drive whose open zone can be
//! empty (4 pins), the pin at the far boundary (θ = π/2) is taken as loaded; if no
//! roller can carry the output torque (2 rollers on the eccentricity ray) all `Q` are
//! zero. No input gives NaN except a non-finite torque or crank angle.

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

use super::DriveGeometry;

/// Tolerance, in pin (or roller) pitches, of the open boundaries of the loaded zone.
const ZONE_TOL_PITCH: f64 = 1e-9;

/// Which form of Eq. 29–32 to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoadForm {
    /// Corrected Eq. 29 (pole at r_C = e·Z_HP/d, h·sin θ) and Eq. 30–32 (factor i).
    #[default]
    Corrected,
    /// As printed: pole at e·Z_L/2 from O and factor Z_L/2 − 1 (only the cos→sin typo
    /// of Eq. 29 fixed). Model-spec §8.10–8.11 say why this is wrong.
    Paper,
}

impl LoadForm {
    /// The name used on the command line and in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            LoadForm::Corrected => "corrected",
            LoadForm::Paper => "paper",
        }
    }

    /// Distance of the pole C1 (where all pin-force lines meet) from the housing
    /// centre O [m]: r_C = e·Z_HP/d (corrected) or e·Z_L/2 (as printed).
    pub fn pole_distance_m(self, g: &DriveGeometry) -> f64 {
        match self {
            LoadForm::Corrected => g.ring_pitch_radius_m(),
            LoadForm::Paper => g.eccentricity_m * f64::from(g.lobes) / 2.0,
        }
    }

    /// Output torque per unit input torque and disc, ΣQ·b / (M_in/Z_D): i (corrected)
    /// or Z_L/2 − 1 (as printed, Eq. 30/32).
    pub fn output_torque_factor(self, g: &DriveGeometry) -> f64 {
        match self {
            LoadForm::Corrected => g.reduction_ratio(),
            LoadForm::Paper => f64::from(g.lobes) / 2.0 - 1.0,
        }
    }
}

impl fmt::Display for LoadForm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for LoadForm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "corrected" => Ok(LoadForm::Corrected),
            "paper" => Ok(LoadForm::Paper),
            other => Err(format!(
                "unknown load form `{other}` (allowed: corrected, paper)"
            )),
        }
    }
}

/// The force between one housing pin and one disc.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PinForce {
    /// Pin index k, 0-based; pin k sits at k·2π/Z_HP in the housing.
    pub index: u32,
    /// Position of the pin in the housing, k·2π/Z_HP, in [0, 2π) [rad].
    pub angle_rad: f64,
    /// Direction α of the line from the pole C1 to the pin centre, measured from the
    /// disc's eccentricity direction (Eq. 29), in (−π, π] [rad].
    pub alpha_rad: f64,
    /// Force magnitude [N] (0 outside the loaded zone).
    pub force_n: f64,
}

/// The force between one output roller and one disc eyelet.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RollerForce {
    /// Roller index j, 0-based; roller j sits at j·2π/Z_OR − φ/i in the housing.
    pub index: u32,
    /// Signed arm b_j about the disc centre B1 [m]; the roller is loaded when its arm
    /// has the sign of the torque.
    pub arm_m: f64,
    /// Force magnitude [N] (0 when unloaded); it acts on the disc along −x̂.
    pub force_n: f64,
}

/// The reaction of the crank (eccentric bearing) on a disc, in the frame of that
/// disc's eccentricity (x from O through B1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CrankReaction {
    /// Component along the eccentricity [N].
    pub x_n: f64,
    /// Component perpendicular to it [N]; `e·y_n = M_in/Z_D` (Eq. 20–21).
    pub y_n: f64,
    /// Magnitude |R| [N].
    pub force_n: f64,
    /// Direction β = atan2(y, x) [rad] (Eq. 21; the paper never gives it, §8.12).
    pub angle_rad: f64,
}

/// All forces on one disc at one crank angle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiscLoads {
    /// Disc index l, 0-based (the paper's disc l + 1).
    pub disc: u32,
    /// Crank (input-shaft) angle φ these loads are for [rad].
    pub crank_rad: f64,
    /// Every housing pin, in index order (Z_HP entries; unloaded pins have 0 N).
    pub pins: Vec<PinForce>,
    /// Every output roller, in index order (Z_OR entries).
    pub rollers: Vec<RollerForce>,
    /// The crank reaction on this disc.
    pub crank: CrankReaction,
}

impl DiscLoads {
    /// The largest pin force [N].
    pub fn max_pin_force_n(&self) -> f64 {
        self.pins.iter().map(|p| p.force_n).fold(0.0, f64::max)
    }

    /// The largest roller force [N].
    pub fn max_roller_force_n(&self) -> f64 {
        self.rollers.iter().map(|r| r.force_n).fold(0.0, f64::max)
    }

    /// Number of pins carrying load.
    pub fn loaded_pins(&self) -> usize {
        self.pins.iter().filter(|p| p.force_n > 0.0).count()
    }

    /// Number of rollers carrying load.
    pub fn loaded_rollers(&self) -> usize {
        self.rollers.iter().filter(|r| r.force_n > 0.0).count()
    }

    /// ΣP [N].
    pub fn pin_force_sum_n(&self) -> f64 {
        self.pins.iter().map(|p| p.force_n).sum()
    }

    /// ΣQ [N].
    pub fn roller_force_sum_n(&self) -> f64 {
        self.rollers.iter().map(|r| r.force_n).sum()
    }

    /// Torque the pins exert about the crank axis through the eccentricity, e·ΣP·sin α
    /// [N·m]: equals this disc's share of the input torque, M_in/Z_D (Eq. 20, 26, 28).
    pub fn pin_input_torque_nm(&self, g: &DriveGeometry) -> f64 {
        g.eccentricity_m
            * self
                .pins
                .iter()
                .map(|p| p.force_n * p.alpha_rad.sin())
                .sum::<f64>()
    }

    /// Output torque through the rollers, ΣQ·b [N·m] (Eq. 22, 30): i·M_in/Z_D in
    /// the corrected form.
    pub fn roller_output_torque_nm(&self) -> f64 {
        self.rollers.iter().map(|r| r.force_n * r.arm_m).sum()
    }
}

/// Eccentricity direction ε_l = φ + l·2π/Z_D of disc `disc` (0-based) at crank angle
/// `crank_rad`, from the housing x axis [rad] (not wrapped).
pub fn eccentricity_angle_rad(g: &DriveGeometry, crank_rad: f64, disc: u32) -> f64 {
    crank_rad + g.disc_phase_rad(disc)
}

/// Wraps `u` (in pitches of a circle of `n` pitches) into [−n/2, n/2).
fn wrap_half(u: f64, n: f64) -> f64 {
    let w = u.rem_euclid(n);
    if w >= n / 2.0 { w - n } else { w }
}

/// Disc phase l·n/Z_D in pitches, exact when it is a whole number.
fn disc_phase_pitches(g: &DriveGeometry, disc: u32, n: u32) -> f64 {
    let d = u64::from(g.discs.max(1));
    let num = u64::from(disc % g.discs.max(1)) * u64::from(n);
    // Both are small integers, so the quotient is exact whenever it is whole.
    num as f64 / d as f64
}

/// Forces on disc `disc` (0-based) at crank angle `crank_rad` under input torque
/// `torque_nm` (model-spec §4). Negative torque mirrors the loaded zone; zero torque
/// gives zero forces.
pub fn disc_loads(
    g: &DriveGeometry,
    torque_nm: f64,
    crank_rad: f64,
    disc: u32,
    form: LoadForm,
) -> DiscLoads {
    // Zero (and NaN) torque take the positive zone; their forces are 0 (NaN).
    let positive = torque_nm >= 0.0 || torque_nm.is_nan();
    let share = torque_nm / f64::from(g.discs.max(1));

    // --- pins (Eq. 27–29) ---
    let z_hp = f64::from(g.pins);
    let quarter = z_hp / 4.0;
    let pin_shift = disc_phase_pitches(g, disc, g.pins) + crank_rad * z_hp / TAU;
    let h = g.pin_circle_radius_m;
    let pole = form.pole_distance_m(g);
    // Per pin: position in pitches on the loaded side (mirrored for negative torque),
    // sin α and cos α of the line C1 → pin.
    let mut pins = Vec::with_capacity(g.pins as usize);
    let mut lines: Vec<(f64, f64, f64)> = Vec::with_capacity(g.pins as usize);
    for k in 0..g.pins {
        let u = wrap_half(f64::from(k) - pin_shift, z_hp);
        let (s, c) = (u * TAU / z_hp).sin_cos();
        // The pole lies inside the pin circle (validated), so the line has a length.
        let (x, y) = (h * c - pole, h * s);
        let len = x.hypot(y);
        pins.push(PinForce {
            index: k,
            angle_rad: f64::from(k) * TAU / z_hp,
            alpha_rad: y.atan2(x),
            force_n: 0.0,
        });
        lines.push((if positive { u } else { -u }, y / len, x / len));
    }
    let in_open = |u: f64| u > ZONE_TOL_PITCH && u < quarter - ZONE_TOL_PITCH;
    let in_closed = |u: f64| u > ZONE_TOL_PITCH && u <= quarter + ZONE_TOL_PITCH;
    // A degenerate drive (4 pins) can have no pin strictly inside the zone: then the
    // pin on the far boundary carries the load.
    let open_zone = lines.iter().any(|l| in_open(l.0));
    let is_loaded = |u: f64| if open_zone { in_open(u) } else { in_closed(u) };
    let sum_sin2: f64 = lines
        .iter()
        .filter(|l| is_loaded(l.0))
        .map(|l| l.1 * l.1)
        .sum();
    // Force balance of the disc, pin part: R_P = Σ P·(cos α, sin α).
    let (mut x, mut y) = (0.0, 0.0);
    if sum_sin2 > 0.0 {
        let scale = share / (g.eccentricity_m * sum_sin2);
        for (p, &(u, sin_a, cos_a)) in pins.iter_mut().zip(&lines) {
            if is_loaded(u) {
                // sin α has the sign of θ, hence of the torque: P ≥ 0.
                p.force_n = scale * sin_a;
                x += p.force_n * cos_a;
                y += p.force_n * sin_a;
            }
        }
    }

    // --- rollers (Eq. 30–32) ---
    let z_or = f64::from(g.rollers);
    let half = z_or / 2.0;
    let carrier_rate = f64::from(g.pins) / f64::from(g.lobes); // 1 + 1/i
    let roller_shift =
        disc_phase_pitches(g, disc, g.rollers) + crank_rad * carrier_rate * z_or / TAU;
    let r_or = g.roller_circle_radius_m;
    let mut rollers = Vec::with_capacity(g.rollers as usize);
    let mut sum_b2 = 0.0;
    for j in 0..g.rollers {
        let v = wrap_half(f64::from(j) - roller_shift, z_or);
        let arm = r_or * (v * TAU / z_or).sin();
        let side = if positive { v } else { -v };
        let on = side > ZONE_TOL_PITCH && side < half - ZONE_TOL_PITCH;
        if on {
            sum_b2 += arm * arm;
        }
        rollers.push((
            RollerForce {
                index: j,
                arm_m: arm,
                force_n: 0.0,
            },
            on,
        ));
    }
    let factor = form.output_torque_factor(g);
    let rollers: Vec<RollerForce> = rollers
        .into_iter()
        .map(|(mut r, on)| {
            if on && sum_b2 > 0.0 {
                r.force_n = share * factor * r.arm_m / sum_b2;
            }
            r
        })
        .collect();

    // --- crank reaction (force balance of the disc) ---
    x += rollers.iter().map(|r| r.force_n).sum::<f64>();
    let crank = CrankReaction {
        x_n: x,
        y_n: y,
        force_n: x.hypot(y),
        angle_rad: y.atan2(x),
    };

    DiscLoads {
        disc,
        crank_rad,
        pins,
        rollers,
        crank,
    }
}

/// Forces on every disc (disc l at crank phase l·2π/Z_D) at crank angle `crank_rad`.
pub fn drive_loads(
    g: &DriveGeometry,
    torque_nm: f64,
    crank_rad: f64,
    form: LoadForm,
) -> Vec<DiscLoads> {
    (0..g.discs)
        .map(|l| disc_loads(g, torque_nm, crank_rad, l, form))
        .collect()
}

/// Per-pin totals over the discs (Fig. 7): element k is Σ_l P_{l,k} [N].
pub fn pin_totals_n(loads: &[DiscLoads]) -> Vec<f64> {
    element_totals(loads.iter().map(|d| d.pins.iter().map(|p| p.force_n)))
}

/// Per-roller totals over the discs (Fig. 7): element j is Σ_l Q_{l,j} [N].
pub fn roller_totals_n(loads: &[DiscLoads]) -> Vec<f64> {
    element_totals(loads.iter().map(|d| d.rollers.iter().map(|r| r.force_n)))
}

fn element_totals<I, J>(per_disc: I) -> Vec<f64>
where
    I: Iterator<Item = J>,
    J: Iterator<Item = f64>,
{
    let mut out: Vec<f64> = Vec::new();
    for forces in per_disc {
        for (k, f) in forces.enumerate() {
            if k >= out.len() {
                out.resize(k + 1, 0.0);
            }
            out[k] += f;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const M: f64 = 9.0;

    fn g() -> DriveGeometry {
        DriveGeometry::fca25g29()
    }

    /// |a − b| ≤ rel·|b|.
    #[track_caller]
    fn close(a: f64, b: f64, rel: f64) {
        assert!(
            (a - b).abs() <= rel * b.abs(),
            "{a} vs {b} (relative {rel})"
        );
    }

    fn sum_sin2(d: &DiscLoads) -> f64 {
        d.pins
            .iter()
            .filter(|p| p.force_n > 0.0)
            .map(|p| p.alpha_rad.sin().powi(2))
            .sum()
    }

    /// Model-spec §4 table, both columns: M_in = 9 N·m, φ = 0, disc 1.
    #[test]
    fn reference_table_corrected_and_paper() {
        let g = g();
        // (form, Σsin², P at pins 1/5/10/14, ΣP, ΣQb, Q rollers 1..=5, R, β°)
        let cases = [
            (
                LoadForm::Corrected,
                10.0024,
                [62.03, 242.01, 299.93, 278.70],
                3399.9,
                87.0,
                [402.78, 697.63, 805.56, 697.63, 402.78],
                4726.9,
                39.39,
            ),
            (
                LoadForm::Paper,
                9.9155,
                [60.61, 240.26, 302.50, 282.74],
                3408.6,
                84.0,
                [388.89, 673.58, 777.78, 673.58, 388.89],
                4681.3,
                39.85,
            ),
        ];
        for (form, s2, p, sp, tq, q, r, beta) in cases {
            let d = disc_loads(&g, M, 0.0, 0, form);
            assert_eq!(d.loaded_pins(), 14, "{form}");
            let loaded: Vec<u32> = d
                .pins
                .iter()
                .filter(|p| p.force_n > 0.0)
                .map(|p| p.index)
                .collect();
            assert_eq!(loaded, (1..=14).collect::<Vec<_>>(), "θ = 6°…84°");
            close(sum_sin2(&d), s2, 1e-3);
            for (k, want) in [1usize, 5, 10, 14].into_iter().zip(p) {
                close(d.pins[k].force_n, want, 1e-3);
            }
            close(d.pin_force_sum_n(), sp, 1e-3);
            close(d.crank.y_n, 3000.0, 1e-9);
            close(d.pin_input_torque_nm(&g), 3.0, 1e-9);
            close(d.roller_output_torque_nm(), tq, 1e-9);
            for (j, want) in (1..=5).zip(q) {
                close(d.rollers[j].force_n, want, 1e-3);
            }
            assert_eq!(d.loaded_rollers(), 5);
            close(d.crank.force_n, r, 1e-3);
            close(d.crank.angle_rad.to_degrees(), beta, 1e-3);
        }
        // α = 90° at θ = 60° in the corrected form: h·cos 60° = r_C.
        let d = disc_loads(&g, M, 0.0, 0, LoadForm::Corrected);
        close(d.pins[10].alpha_rad, PI / 2.0, 1e-12);
        close(d.max_pin_force_n(), 299.93, 1e-4);
        close(d.max_roller_force_n(), 805.56, 1e-4);
    }

    /// Range over φ on the 0.1° grid of model-spec §4.
    #[test]
    fn range_over_crank_angle() {
        let g = g();
        let (mut p, mut q, mut r) = ([f64::MAX, 0.0], [f64::MAX, 0.0], [f64::MAX, 0.0]);
        for n in 0..3600 {
            let phi = f64::from(n) * TAU / 3600.0;
            let d = disc_loads(&g, M, phi, 0, LoadForm::Corrected);
            let n_loaded = d.loaded_pins();
            assert!(n_loaded == 14 || n_loaded == 15, "{n_loaded} at {phi}");
            for (acc, v) in [
                (&mut p, d.max_pin_force_n()),
                (&mut q, d.max_roller_force_n()),
                (&mut r, d.crank.force_n),
            ] {
                acc[0] = acc[0].min(v);
                acc[1] = acc[1].max(v);
            }
        }
        close(p[0], 278.04, 1e-3);
        close(p[1], 299.93, 1e-3);
        close(q[0], 778.1, 1e-3);
        close(q[1], 805.6, 1e-3);
        close(r[0], 4608.6, 1e-3);
        close(r[1], 4809.3, 1e-3);
    }

    /// Fig. 7: three discs at φ = 0.
    #[test]
    fn three_discs_at_zero() {
        let g = g();
        let loads = drive_loads(&g, M, 0.0, LoadForm::Corrected);
        assert_eq!(loads.len(), 3);
        let pins = pin_totals_n(&loads);
        assert_eq!(pins.len(), 60);
        assert_eq!(pins.iter().filter(|&&p| p > 0.0).count(), 42);
        assert_eq!(pins.iter().filter(|&&p| p == 0.0).count(), 18);
        close(pins.iter().sum::<f64>(), 10199.7, 1e-4);
        // No pin is loaded by two discs (zones 90° wide, discs 120° apart).
        for k in 0..60 {
            let n = loads.iter().filter(|d| d.pins[k].force_n > 0.0).count();
            assert!(n <= 1, "pin {k} loaded by {n} discs");
        }
        let rollers = roller_totals_n(&loads);
        assert_eq!(rollers.len(), 12);
        for (j, q) in rollers.iter().enumerate() {
            let want = if j % 2 == 0 { 697.63 } else { 805.56 };
            close(*q, want, 1e-4);
        }
        // Each disc is disc 1 turned by 120° = 20 pins.
        for (l, d) in loads.iter().enumerate() {
            for k in 0..60 {
                close(
                    d.pins[(k + 20 * l) % 60].force_n + 1.0,
                    loads[0].pins[k].force_n + 1.0,
                    1e-12,
                );
            }
        }
    }

    #[test]
    fn max_pin_force_against_pin_circle_radius() {
        for (h, want) in [
            (0.045, 277.75),
            (0.055, 292.76),
            (0.065, 305.83),
            (0.075, 317.04),
        ] {
            let g = DriveGeometry {
                pin_circle_radius_m: h,
                ..g()
            };
            let d = disc_loads(&g, M, 0.0, 0, LoadForm::Corrected);
            close(d.max_pin_force_n(), want, 1e-3);
        }
    }

    #[test]
    fn roller_forces_scale_as_inverse_roller_circle_radius() {
        let base = disc_loads(&g(), M, 0.3, 1, LoadForm::Corrected);
        for r_or in [0.018, 0.024, 0.030] {
            let g = DriveGeometry {
                roller_circle_radius_m: r_or,
                ..g()
            };
            let d = disc_loads(&g, M, 0.3, 1, LoadForm::Corrected);
            for (a, b) in d.rollers.iter().zip(&base.rollers) {
                close(a.force_n * r_or + 1e-9, b.force_n * 0.036 + 1e-9, 1e-12);
            }
        }
    }

    /// The pin forces all pass through C1, at r_C from O: their moment about O is
    /// r_C·ΣP sin α = 30e·3000 = 90 N·m = input share + output share.
    #[test]
    fn moment_of_pin_forces_about_housing_centre() {
        let g = g();
        let d = disc_loads(&g, M, 0.0, 0, LoadForm::Corrected);
        let h = g.pin_circle_radius_m;
        let moment: f64 = d
            .pins
            .iter()
            .map(|p| {
                let theta = p.angle_rad; // disc 1 at φ = 0: housing frame = disc frame
                let (x, y) = (h * theta.cos(), h * theta.sin());
                let (fx, fy) = (
                    -p.force_n * p.alpha_rad.cos(),
                    -p.force_n * p.alpha_rad.sin(),
                );
                x * fy - y * fx
            })
            .sum();
        close(-moment, 90.0, 1e-9);
        close(-moment, M / 3.0 + 29.0 * M / 3.0, 1e-9);
    }

    /// Torque balance (Eq. 20–22, 26, 28, 30) over many crank angles, every disc, both
    /// signs of torque, both forms.
    #[test]
    fn torque_and_force_balance_everywhere() {
        let g = g();
        for form in [LoadForm::Corrected, LoadForm::Paper] {
            let factor = form.output_torque_factor(&g);
            for torque in [9.0, -9.0, 123.4, -0.5] {
                for n in 0..500 {
                    let phi = -7.0 + 14.0 * f64::from(n) / 500.0;
                    for d in drive_loads(&g, torque, phi, form) {
                        let share = torque / 3.0;
                        close(d.pin_input_torque_nm(&g), share, 1e-9);
                        close(d.roller_output_torque_nm(), factor * share, 1e-9);
                        close(d.crank.y_n * g.eccentricity_m, share, 1e-9);
                        assert!(d.pins.iter().all(|p| p.force_n >= 0.0));
                        assert!(d.rollers.iter().all(|r| r.force_n >= 0.0));
                        // Forces in x: R_x = ΣP cos α + ΣQ.
                        let px: f64 = d.pins.iter().map(|p| p.force_n * p.alpha_rad.cos()).sum();
                        close(d.crank.x_n, px + d.roller_force_sum_n(), 1e-12);
                    }
                }
            }
        }
    }

    /// Negative torque mirrors the loaded zone about the eccentricity ray.
    #[test]
    fn negative_torque_mirrors() {
        let g = g();
        for phi in [0.0, 0.05, 1.3, -2.2] {
            let neg = disc_loads(&g, -M, phi, 0, LoadForm::Corrected);
            let pos = disc_loads(&g, M, -phi, 0, LoadForm::Corrected);
            for k in 0..60 {
                let a = neg.pins[k].force_n;
                let b = pos.pins[(60 - k) % 60].force_n;
                assert!((a - b).abs() < 1e-9, "pin {k}: {a} vs {b}");
            }
            for j in 0..12 {
                let a = neg.rollers[j].force_n;
                let b = pos.rollers[(12 - j) % 12].force_n;
                assert!((a - b).abs() < 1e-9, "roller {j}: {a} vs {b}");
            }
            close(neg.crank.x_n, pos.crank.x_n, 1e-9);
            close(neg.crank.y_n, -pos.crank.y_n, 1e-9);
            // Loaded pins lie at −90° < θ < 0.
            for p in neg.pins.iter().filter(|p| p.force_n > 0.0) {
                let theta = wrap_half((p.angle_rad - phi) / TAU * 60.0, 60.0) * TAU / 60.0;
                assert!(theta < 0.0 && theta > -PI / 2.0, "θ = {theta}");
            }
        }
    }

    #[test]
    fn zero_torque_gives_zero_forces() {
        for d in drive_loads(&g(), 0.0, 0.7, LoadForm::Corrected) {
            assert!(d.pins.iter().all(|p| p.force_n == 0.0));
            assert!(d.rollers.iter().all(|r| r.force_n == 0.0));
            assert_eq!(d.crank.force_n, 0.0);
            assert!(d.crank.angle_rad.is_finite());
            assert!(d.pins.iter().all(|p| p.alpha_rad.is_finite()));
        }
    }

    /// A 3-lobe, 4-pin, 2-roller drive hits both degenerate cases at φ = 0.
    #[test]
    fn degenerate_drive_gives_no_nan() {
        let g = DriveGeometry {
            discs: 1,
            lobes: 3,
            pins: 4,
            rollers: 2,
            ..g()
        };
        let d = disc_loads(&g, M, 0.0, 0, LoadForm::Corrected);
        assert_eq!(d.loaded_pins(), 1);
        close(d.pin_input_torque_nm(&g), M, 1e-9);
        assert!(d.rollers.iter().all(|r| r.force_n == 0.0));
        assert!(d.crank.force_n.is_finite());
        let d = disc_loads(&g, M, 0.4, 0, LoadForm::Corrected);
        close(d.roller_output_torque_nm(), 3.0 * M, 1e-9);
    }

    #[test]
    fn zone_boundaries_are_stable_at_whole_pitches() {
        let g = g();
        for n in 0..60 {
            let phi = (6.0 * f64::from(n)).to_radians();
            let d = disc_loads(&g, M, phi, 0, LoadForm::Corrected);
            assert_eq!(d.loaded_pins(), 14, "φ = {}°", 6 * n);
        }
    }

    #[test]
    fn load_form_names() {
        assert_eq!("paper".parse::<LoadForm>(), Ok(LoadForm::Paper));
        assert_eq!("corrected".parse::<LoadForm>(), Ok(LoadForm::Corrected));
        assert!(
            "printed"
                .parse::<LoadForm>()
                .unwrap_err()
                .contains("corrected, paper")
        );
        assert_eq!(LoadForm::default(), LoadForm::Corrected);
    }

    #[test]
    fn eccentricity_angle_of_discs() {
        let g = g();
        close(
            eccentricity_angle_rad(&g, 0.1, 2),
            0.1 + 4.0 * PI / 3.0,
            1e-15,
        );
    }

    /// Seeded random drives: the torque balances hold for any geometry, crank angle
    /// and torque sign, and no force is negative or NaN.
    #[test]
    fn balances_hold_on_random_drives() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
        for _ in 0..300 {
            let lobes = rng.random_range(5..80u32);
            let pins = lobes + rng.random_range(1..=3u32);
            let e = rng.random_range(0.5e-3..2e-3);
            let r_c = e * f64::from(pins) / f64::from(pins - lobes);
            let h = r_c * rng.random_range(1.1..3.0);
            let g = DriveGeometry {
                discs: rng.random_range(1..=5),
                lobes,
                pins,
                rollers: rng.random_range(3..=16),
                eccentricity_m: e,
                pin_circle_radius_m: h,
                roller_circle_radius_m: h * rng.random_range(0.2..0.7),
                roller_radius_m: h * 0.05,
                pin_radius_m: h * 0.03,
                ..g()
            };
            let torque = rng.random_range(-50.0..50.0);
            let phi = rng.random_range(-10.0..10.0);
            for form in [LoadForm::Corrected, LoadForm::Paper] {
                for d in drive_loads(&g, torque, phi, form) {
                    let share = torque / f64::from(g.discs);
                    close(d.pin_input_torque_nm(&g), share, 1e-9);
                    close(
                        d.roller_output_torque_nm(),
                        form.output_torque_factor(&g) * share,
                        1e-9,
                    );
                    assert!(d.loaded_pins() >= 1 && d.loaded_rollers() >= 1, "{g:?}");
                    assert!(d.pins.iter().all(|p| p.force_n >= 0.0));
                    assert!(d.rollers.iter().all(|r| r.force_n >= 0.0));
                    assert!(d.crank.force_n.is_finite());
                }
            }
        }
    }
}
