//! Robot-joint motion: point-to-point moves with a dwell after each, repeated.
//!
//! A joint of an industrial robot rarely holds a speed: it moves a few revolutions of
//! the input shaft, stops, dwells, and moves again, often back where it came from. A
//! [`MoveCycle`] describes that motion exactly, so that the simulator can feed the order
//! tracking with what such a joint does:
//!
//! * each move travels `revs` input revolutions, from standstill to standstill;
//! * its speed profile is a **trapezoid** (acceleration limited to `accel_hz_s`, then a
//!   cruise at `speed_hz`, then the mirror deceleration) or, with a jerk limit
//!   `jerk_hz_s2`, an **S-curve** (the acceleration itself ramps at ±jerk, the
//!   "7-segment" profile of motion controllers);
//! * a move too short to reach the cruise speed peaks lower (a triangle, or for the
//!   S-curve a profile that never reaches full acceleration), so any distance is valid;
//! * the shaft then dwells `dwell_s` seconds at standstill;
//! * with `back_and_forth` the next move returns (a cycle is out and back: its net
//!   travel is 0); otherwise every move goes the same way.
//!
//! Speed and angle are exact piecewise polynomials (speed quadratic, angle cubic in
//! time), so `turns(t)` is the exact integral of `speed_hz(t)` and the simulator's
//! angle has no integration error.

/// A piece of constant jerk: speed `v0 + a0·τ + ½·j·τ²`, `τ ∈ [0, duration)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    start_s: f64,
    duration_s: f64,
    turns0: f64,
    v0: f64,
    a0: f64,
    jerk: f64,
}

impl Piece {
    fn speed(&self, tau: f64) -> f64 {
        self.v0 + self.a0 * tau + 0.5 * self.jerk * tau * tau
    }

    fn turns(&self, tau: f64) -> f64 {
        self.turns0 + tau * (self.v0 + tau * (0.5 * self.a0 + tau * self.jerk / 6.0))
    }
}

/// The motion of a robot joint's input shaft (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct MoveCycle {
    revs: f64,
    speed_hz: f64,
    accel_hz_s: f64,
    jerk_hz_s2: Option<f64>,
    dwell_s: f64,
    back_and_forth: bool,
    /// One cycle's pieces (one move and dwell, or out, dwell, back, dwell).
    pieces: Vec<Piece>,
    period_s: f64,
    /// Net revolutions of one cycle (0 for back and forth).
    net_turns: f64,
    /// The speed a move peaks at (≤ `speed_hz`).
    peak_hz: f64,
}

/// A bad move description: the key and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {why}")]
pub struct MoveError {
    pub key: &'static str,
    pub value: String,
    pub why: String,
}

fn check(key: &'static str, v: f64, ok: bool, why: &str) -> Result<(), MoveError> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(MoveError {
            key,
            value: format!("{v:?}"),
            why: why.into(),
        })
    }
}

/// Speed gained [Hz] and revolutions travelled while accelerating from standstill to
/// `v` [Hz] with acceleration ≤ `a` and jerk ≤ `j` (symmetric S-curve; `j = ∞` is a
/// trapezoid's ramp): returns (duration, revolutions).
fn ramp(v: f64, a: f64, j: Option<f64>) -> (f64, f64) {
    let t = match j {
        None => v / a,
        Some(j) if v >= a * a / j => v / a + a / j,
        Some(j) => 2.0 * (v / j).sqrt(),
    };
    // The speed of a symmetric ramp is point-symmetric about its middle: mean v/2.
    (t, 0.5 * v * t)
}

impl MoveCycle {
    /// A cycle of moves of `revs` revolutions (> 0) at up to `speed_hz` (> 0),
    /// `accel_hz_s` (> 0), jerk `jerk_hz_s2` (> 0; `None`: a trapezoid), each followed
    /// by `dwell_s` (≥ 0) of standstill; `back_and_forth` alternates the direction.
    pub fn new(
        revs: f64,
        speed_hz: f64,
        accel_hz_s: f64,
        jerk_hz_s2: Option<f64>,
        dwell_s: f64,
        back_and_forth: bool,
    ) -> Result<Self, MoveError> {
        check(
            "revs",
            revs,
            revs > 0.0 && revs <= 1e6,
            "allowed: 0 < revs ≤ 1e6 input revolutions a move",
        )?;
        check(
            "speed_hz",
            speed_hz,
            speed_hz > 0.0 && speed_hz <= 1e4,
            "allowed: 0 < speed ≤ 1e4 Hz (the cruise speed; the sign comes from the direction)",
        )?;
        check(
            "accel_hz_s",
            accel_hz_s,
            accel_hz_s > 0.0 && accel_hz_s <= 1e6,
            "allowed: 0 < acceleration ≤ 1e6 Hz/s",
        )?;
        if let Some(j) = jerk_hz_s2 {
            check(
                "jerk_hz_s2",
                j,
                j > 0.0 && j <= 1e9,
                "allowed: 0 < jerk ≤ 1e9 Hz/s² (leave it out for a trapezoid)",
            )?;
        }
        check(
            "dwell_s",
            dwell_s,
            (0.0..=1e6).contains(&dwell_s),
            "allowed: 0 ≤ dwell ≤ 1e6 s",
        )?;
        // The peak speed: the cruise speed if the move is long enough for both ramps,
        // else the largest speed whose two ramps cover the distance (bisection: the
        // ramp's distance grows monotonically with the speed).
        let peak = if 2.0 * ramp(speed_hz, accel_hz_s, jerk_hz_s2).1 <= revs {
            speed_hz
        } else {
            let (mut lo, mut hi) = (0.0, speed_hz);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if 2.0 * ramp(mid, accel_hz_s, jerk_hz_s2).1 <= revs {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo
        };
        let mut cycle = Self {
            revs,
            speed_hz,
            accel_hz_s,
            jerk_hz_s2,
            dwell_s,
            back_and_forth,
            pieces: Vec::new(),
            period_s: 0.0,
            net_turns: 0.0,
            peak_hz: peak,
        };
        let moves = if back_and_forth {
            [1.0, -1.0]
        } else {
            [1.0, 1.0]
        };
        cycle.integrate(&moves);
        Ok(cycle)
    }

    /// One move's phases as (duration, jerk, acceleration at its start), from
    /// standstill to standstill, forward.
    fn move_phases(&self) -> Vec<(f64, f64, f64)> {
        let v = self.peak_hz;
        let a = self.accel_hz_s;
        let mut ph: Vec<(f64, f64, f64)> = Vec::with_capacity(8);
        let (t_ramp, d_ramp) = ramp(v, a, self.jerk_hz_s2);
        let cruise = ((self.revs - 2.0 * d_ramp) / v).max(0.0);
        match self.jerk_hz_s2 {
            None => {
                ph.push((t_ramp, 0.0, a));
                ph.push((cruise, 0.0, 0.0));
                ph.push((t_ramp, 0.0, -a));
            }
            Some(j) => {
                if v >= a * a / j {
                    let tj = a / j;
                    let ta = t_ramp - 2.0 * tj;
                    ph.push((tj, j, 0.0));
                    ph.push((ta, 0.0, a));
                    ph.push((tj, -j, a));
                    ph.push((cruise, 0.0, 0.0));
                    ph.push((tj, -j, 0.0));
                    ph.push((ta, 0.0, -a));
                    ph.push((tj, j, -a));
                } else {
                    let h = 0.5 * t_ramp;
                    let peak_a = j * h;
                    ph.push((h, j, 0.0));
                    ph.push((h, -j, peak_a));
                    ph.push((cruise, 0.0, 0.0));
                    ph.push((h, -j, 0.0));
                    ph.push((h, j, -peak_a));
                }
            }
        }
        ph
    }

    /// Builds the pieces of one cycle: each phase's jerk and starting acceleration,
    /// the speed and revolutions carried from the phase before (exact polynomials).
    fn integrate(&mut self, moves: &[f64; 2]) {
        self.pieces.clear();
        let (mut t, mut x) = (0.0, 0.0);
        for &sign in moves {
            let mut v = 0.0;
            for (duration, jerk, a0) in self.move_phases() {
                if duration <= 0.0 {
                    continue;
                }
                let p = Piece {
                    start_s: t,
                    duration_s: duration,
                    turns0: x,
                    v0: v,
                    a0: sign * a0,
                    jerk: sign * jerk,
                };
                v = p.speed(duration);
                x = p.turns(duration);
                t += duration;
                self.pieces.push(p);
            }
            // A move ends at standstill (without the rounding of its last ramp).
            if self.dwell_s > 0.0 {
                self.pieces.push(Piece {
                    start_s: t,
                    duration_s: self.dwell_s,
                    turns0: x,
                    v0: 0.0,
                    a0: 0.0,
                    jerk: 0.0,
                });
                t += self.dwell_s;
            }
        }
        self.period_s = t;
        self.net_turns = x;
    }

    fn locate(&self, t: f64) -> (f64, &Piece) {
        let cycles = (t / self.period_s).floor();
        let within = t - cycles * self.period_s;
        let i = self
            .pieces
            .partition_point(|p| p.start_s <= within)
            .saturating_sub(1);
        (cycles, &self.pieces[i])
    }

    /// Speed at `t` [Hz] (signed; the first move turns forward, from t = 0).
    pub fn speed_hz(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let (cycles, p) = self.locate(t);
        let tau = (t - cycles * self.period_s - p.start_s).clamp(0.0, p.duration_s);
        p.speed(tau)
    }

    /// Revolutions from 0 to `t` (the exact integral of the speed; 0 before t = 0).
    pub fn turns(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let (cycles, p) = self.locate(t);
        let tau = (t - cycles * self.period_s - p.start_s).clamp(0.0, p.duration_s);
        cycles * self.net_turns + p.turns(tau)
    }

    /// The peak speed of a move [Hz]: `speed_hz`, or less for a short move.
    pub fn peak_hz(&self) -> f64 {
        self.peak_hz
    }

    /// True when a move is long enough to reach the cruise speed.
    pub fn reaches_cruise(&self) -> bool {
        self.peak_hz >= self.speed_hz
    }

    /// Duration of one cycle [s].
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Duration of one move, standstill to standstill, without the dwell [s].
    pub fn move_s(&self) -> f64 {
        0.5 * self.period_s - self.dwell_s
    }

    /// Fraction of the time the shaft stands still (the dwells).
    pub fn dwell_fraction(&self) -> f64 {
        2.0 * self.dwell_s / self.period_s
    }

    /// The description, for messages and metadata.
    pub fn describe(&self) -> String {
        let shape = match self.jerk_hz_s2 {
            Some(j) => format!("S-curve, jerk {j} Hz/s²"),
            None => "trapezoid".into(),
        };
        format!(
            "{} moves of {} rev at up to {} Hz ({} Hz/s, {shape}), dwell {} s{}",
            if self.back_and_forth {
                "back-and-forth"
            } else {
                "one-way"
            },
            self.revs,
            self.speed_hz,
            self.accel_hz_s,
            self.dwell_s,
            if !self.reaches_cruise() {
                format!(
                    " (too short for the cruise speed: peaks at {:.4} Hz)",
                    self.peak_hz
                )
            } else {
                String::new()
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numeric_turns(m: &MoveCycle, t: f64) -> f64 {
        // Simpson's rule on the speed, fine steps.
        let n = 200_000;
        let h = t / n as f64;
        let mut s = m.speed_hz(0.0) + m.speed_hz(t);
        for i in 1..n {
            let w = if i % 2 == 1 { 4.0 } else { 2.0 };
            s += w * m.speed_hz(i as f64 * h);
        }
        s * h / 3.0
    }

    #[test]
    fn trapezoid_travels_its_distance_and_returns() {
        let m = MoveCycle::new(5.0, 4.0, 20.0, None, 0.5, true).unwrap();
        // Ramps of 0.2 s covering 0.4 rev each; cruise (5 − 0.8)/4 = 1.05 s.
        assert!((m.move_s() - 1.45).abs() < 1e-12, "{}", m.move_s());
        assert!((m.period_s() - 2.0 * (1.45 + 0.5)).abs() < 1e-12);
        let end_out = m.move_s();
        assert!((m.turns(end_out) - 5.0).abs() < 1e-12);
        assert!(m.speed_hz(end_out - 1e-9).abs() < 1e-6);
        assert!((m.speed_hz(0.7) - 4.0).abs() < 1e-12);
        // Back: after the second move the shaft is home, every cycle.
        assert!(m.turns(m.period_s()).abs() < 1e-9);
        assert!(m.turns(3.0 * m.period_s() + 1e-9).abs() < 1e-9);
        assert!((m.speed_hz(m.period_s() / 2.0 + 0.7) + 4.0).abs() < 1e-12);
        // In the dwells it stands still.
        assert_eq!(m.speed_hz(end_out + 0.25), 0.0);
        assert!((m.dwell_fraction() - 1.0 / 3.9).abs() < 1e-12);
    }

    #[test]
    fn s_curve_is_smooth_and_exactly_integrated() {
        let m = MoveCycle::new(6.0, 4.0, 20.0, Some(200.0), 0.3, true).unwrap();
        assert_eq!(m.peak_hz(), 4.0);
        // Continuity of speed (and of acceleration: the difference quotient is small).
        let mut prev = m.speed_hz(0.0);
        let dt = 1e-5;
        let mut max_step: f64 = 0.0;
        let mut t = dt;
        while t < m.period_s() {
            let v = m.speed_hz(t);
            max_step = max_step.max((v - prev).abs());
            prev = v;
            t += dt;
        }
        // |Δv| ≤ a·dt = 2e-4 Hz.
        assert!(max_step <= 20.0 * dt * 1.0001, "{max_step}");
        for &t in &[0.05, 0.31, 1.0, 1.77, 2.5, 3.3] {
            let (exact, num) = (m.turns(t), numeric_turns(&m, t));
            assert!((exact - num).abs() < 1e-9, "t {t}: {exact} vs {num}");
        }
        assert!((m.turns(m.move_s()) - 6.0).abs() < 1e-9);
        assert!(m.turns(m.period_s()).abs() < 1e-9);
    }

    #[test]
    fn short_moves_peak_lower_and_still_arrive() {
        // 0.2 rev at a 20 Hz/s ramp cannot reach 4 Hz (that needs 0.8 rev).
        for jerk in [None, Some(100.0), Some(1e4)] {
            let m = MoveCycle::new(0.2, 4.0, 20.0, jerk, 0.1, false).unwrap();
            assert!(m.peak_hz() < 4.0, "{jerk:?}");
            assert!((m.turns(m.move_s()) - 0.2).abs() < 1e-9, "{jerk:?}");
            // One-way: every cycle adds 2 moves.
            assert!((m.turns(2.0 * m.period_s() + 1e-12) - 0.8).abs() < 1e-9);
            assert!(m.speed_hz(0.5 * m.move_s()) > 0.0);
            assert!(m.describe().contains("peaks at"), "{}", m.describe());
        }
    }

    #[test]
    fn bad_values_name_the_key() {
        let e = MoveCycle::new(0.0, 4.0, 20.0, None, 0.0, true).unwrap_err();
        assert_eq!(e.key, "revs");
        let e = MoveCycle::new(1.0, -4.0, 20.0, None, 0.0, true).unwrap_err();
        assert_eq!(e.key, "speed_hz");
        let e = MoveCycle::new(1.0, 4.0, f64::NAN, None, 0.0, true).unwrap_err();
        assert_eq!(e.key, "accel_hz_s");
        let e = MoveCycle::new(1.0, 4.0, 20.0, Some(0.0), 0.0, true).unwrap_err();
        assert_eq!(e.key, "jerk_hz_s2");
        let e = MoveCycle::new(1.0, 4.0, 20.0, None, -1.0, true).unwrap_err();
        assert!(e.to_string().contains("dwell_s = -1.0"), "{e}");
    }
}
