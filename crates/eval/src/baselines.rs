//! Baselines the learned models are compared with, on the same cases and steps.
//!
//! Each predicts a vehicle's position and speed at steps 1..=n from its state at the
//! prediction start. None of them samples, so their RMSE is over steps only.

use serde::Serialize;

/// Peak lateral speed of the lane-change baseline (m/s): the median peak lateral speed of the
/// real US-101 lane changes (docs/calibration.md).
pub const LANE_CHANGE_LATERAL_SPEED: f64 = 1.0;

/// A baseline predictor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Baseline {
    /// Lateral and longitudinal speed held.
    ConstantVelocity,
    /// Lateral speed and longitudinal acceleration held (speed floored at 0).
    ConstantAcceleration,
    /// Constant speed; laterally a cubic from the current position and lateral speed that
    /// reaches the crossed lane mark at the true crossing time with
    /// [`LANE_CHANGE_LATERAL_SPEED`]; for a lane keep, the lateral position held.
    LaneChange,
}

impl Baseline {
    /// All baselines, in table order.
    pub const ALL: [Baseline; 3] = [
        Baseline::ConstantVelocity,
        Baseline::ConstantAcceleration,
        Baseline::LaneChange,
    ];

    /// Key in the JSON report.
    pub fn key(self) -> &'static str {
        match self {
            Baseline::ConstantVelocity => "constant_velocity",
            Baseline::ConstantAcceleration => "constant_acceleration",
            Baseline::LaneChange => "lane_change",
        }
    }

    /// Name in tables.
    pub fn label(self) -> &'static str {
        match self {
            Baseline::ConstantVelocity => "constant velocity",
            Baseline::ConstantAcceleration => "constant acceleration",
            Baseline::LaneChange => "lane-change kinematic (true crossing time)",
        }
    }
}

/// A vehicle's state at the prediction start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// Lateral position (m).
    pub x: f64,
    /// Longitudinal position (m).
    pub y: f64,
    /// Lateral speed (m/s).
    pub lateral_velocity: f64,
    /// Longitudinal speed (m/s).
    pub speed: f64,
    /// Longitudinal acceleration (m/s^2).
    pub acceleration: f64,
}

/// Where and when a lane change crosses its mark, for [`Baseline::LaneChange`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    /// Lateral position of the mark (m).
    pub mark: f64,
    /// Time from the start to the crossing (s).
    pub time: f64,
}

/// (lateral position, longitudinal position, speed) at steps 1..=n of length `dt`.
pub fn predict(
    b: Baseline,
    s: &Start,
    crossing: Option<Crossing>,
    n: usize,
    dt: f64,
) -> Vec<[f64; 3]> {
    (1..=n)
        .map(|k| {
            let t = k as f64 * dt;
            let cv_y = s.y + s.speed * t;
            match b {
                Baseline::ConstantVelocity => [s.x + s.lateral_velocity * t, cv_y, s.speed],
                Baseline::ConstantAcceleration => {
                    // Braking stops at zero speed and stays there.
                    let moving = if s.acceleration < 0.0 {
                        t.min(s.speed / -s.acceleration)
                    } else {
                        t
                    };
                    [
                        s.x + s.lateral_velocity * t,
                        s.y + s.speed * moving + 0.5 * s.acceleration * moving * moving,
                        (s.speed + s.acceleration * t).max(0.0),
                    ]
                }
                Baseline::LaneChange => match crossing {
                    None => [s.x, cv_y, s.speed],
                    Some(c) => [lateral_cubic(s, &c, t), cv_y, s.speed],
                },
            }
        })
        .collect()
}

/// The Intelligent Driver Model's parameters: Treiber and Kesting's motorway set (Traffic Flow
/// Dynamics, table 11.2), the desired speed being the vehicle's own at the start or its
/// leader's, whichever is higher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Idm {
    /// Maximum acceleration (m/s^2).
    pub a: f64,
    /// Comfortable deceleration (m/s^2).
    pub b: f64,
    /// Desired time gap (s).
    pub time_gap: f64,
    /// Standstill gap (m).
    pub s0: f64,
    /// Acceleration exponent.
    pub delta: f64,
}

impl Default for Idm {
    fn default() -> Self {
        Idm {
            a: 1.0,
            b: 1.5,
            time_gap: 1.0,
            s0: 2.0,
            delta: 4.0,
        }
    }
}

/// The leader an IDM follower reacts to: where its rear is and how fast it goes (held).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leader {
    /// Longitudinal position of its rear (its front minus its length) at the start (m).
    pub rear: f64,
    /// Its speed, held over the horizon (m/s).
    pub speed: f64,
}

/// (lateral, longitudinal, speed) at steps 1..=n of an IDM follower of `leader` (none: a free
/// road at the own speed, so constant speed), its lateral position held. Ballistic update per
/// step: the speed changes by the IDM acceleration (floored at 0), the position by the mean
/// speed over the step.
pub fn idm_follower(
    s: &Start,
    leader: Option<&Leader>,
    idm: &Idm,
    n: usize,
    dt: f64,
) -> Vec<[f64; 3]> {
    let v0 = leader.map_or(s.speed, |l| s.speed.max(l.speed)).max(0.1);
    let (mut y, mut v) = (s.y, s.speed.max(0.0));
    (1..=n)
        .map(|k| {
            let t = (k - 1) as f64 * dt;
            let interaction = leader.map_or(0.0, |l| {
                let gap = (l.rear + l.speed * t - y).max(0.1);
                let dv = v - l.speed;
                let wanted =
                    idm.s0 + (v * idm.time_gap + v * dv / (2.0 * (idm.a * idm.b).sqrt())).max(0.0);
                (wanted / gap).powi(2)
            });
            let acc = idm.a * (1.0 - (v / v0).powf(idm.delta) - interaction);
            let v1 = (v + acc * dt).max(0.0);
            y += 0.5 * (v + v1) * dt;
            v = v1;
            [s.x, y, v]
        })
        .collect()
}

/// Cubic Hermite from (x, lateral speed) at 0 to (mark, +-LANE_CHANGE_LATERAL_SPEED) at the
/// crossing time; past it, straight on at that speed.
fn lateral_cubic(s: &Start, c: &Crossing, t: f64) -> f64 {
    let v1 = LANE_CHANGE_LATERAL_SPEED * (c.mark - s.x).signum();
    let h = c.time.max(1e-6);
    if t >= h {
        return c.mark + v1 * (t - h);
    }
    let u = t / h;
    let (h00, h10, h01, h11) = (
        2.0 * u.powi(3) - 3.0 * u * u + 1.0,
        u.powi(3) - 2.0 * u * u + u,
        -2.0 * u.powi(3) + 3.0 * u * u,
        u.powi(3) - u * u,
    );
    h00 * s.x + h10 * h * s.lateral_velocity + h01 * c.mark + h11 * h * v1
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Start = Start {
        x: 2.0,
        y: 0.0,
        lateral_velocity: 0.5,
        speed: 10.0,
        acceleration: -4.0,
    };

    #[test]
    fn constant_velocity_and_acceleration_by_hand() {
        let cv = predict(Baseline::ConstantVelocity, &S, None, 3, 1.0);
        assert_eq!(
            cv,
            vec![[2.5, 10.0, 10.0], [3.0, 20.0, 10.0], [3.5, 30.0, 10.0]]
        );
        let ca = predict(Baseline::ConstantAcceleration, &S, None, 3, 1.0);
        // Speed 10 - 4t, floored at 0 after 2.5 s, where it has gone 12.5 m.
        assert_eq!(
            ca,
            vec![[2.5, 8.0, 6.0], [3.0, 12.0, 2.0], [3.5, 12.5, 0.0]]
        );
    }

    #[test]
    fn lane_change_meets_the_mark_at_the_crossing() {
        let c = Crossing {
            mark: 3.7,
            time: 2.0,
        };
        let p = predict(Baseline::LaneChange, &S, Some(c), 20, 0.1);
        assert!((p[19][0] - 3.7).abs() < 1e-12);
        // Starts with the current lateral speed: first step ~ x + v dt.
        assert!((p[0][0] - (2.0 + 0.5 * 0.1)).abs() < 0.01);
        // Ends with the baseline's lateral speed: the last step's slope.
        let slope = (p[19][0] - p[18][0]) / 0.1;
        assert!((slope - LANE_CHANGE_LATERAL_SPEED).abs() < 0.05);
        assert!(p.iter().all(|q| q[2] == 10.0));
        // A lane keep holds the lateral position.
        let k = predict(Baseline::LaneChange, &S, None, 2, 0.1);
        assert_eq!(k, vec![[2.0, 1.0, 10.0], [2.0, 2.0, 10.0]]);
    }

    #[test]
    fn idm_follower_by_hand() {
        let s = Start {
            x: 1.5,
            y: 0.0,
            lateral_velocity: 0.4,
            speed: 10.0,
            acceleration: 2.0,
        };
        let idm = Idm::default();
        // No leader: the desired speed is the own one, so constant speed in the lane.
        let free = idm_follower(&s, None, &idm, 3, 0.1);
        for (k, p) in free.iter().enumerate() {
            assert!((p[0] - 1.5).abs() < 1e-12 && (p[2] - 10.0).abs() < 1e-12);
            assert!((p[1] - (k + 1) as f64).abs() < 1e-12, "{p:?}");
        }
        // A standing leader's rear 20 m ahead: s* = 2 + 10 * 1 + 10 * 10 / (2 sqrt(1.5)), the
        // first step's acceleration 1 - 1 - (s* / 20)^2.
        let stop = Leader {
            rear: 20.0,
            speed: 0.0,
        };
        let p = idm_follower(&s, Some(&stop), &idm, 100, 0.1);
        let wanted = 2.0 + 10.0 + 100.0 / (2.0 * 1.5f64.sqrt());
        let v1 = 10.0 - 0.1 * (wanted / 20.0).powi(2);
        assert!((p[0][2] - v1).abs() < 1e-12, "{:?}", p[0]);
        assert!((p[0][1] - 0.05 * (10.0 + v1)).abs() < 1e-12);
        // It stops behind the leader and stays there.
        assert!(
            p.iter().all(|q| q[1] < 20.0) && p[99][2] == 0.0,
            "{:?}",
            p[99]
        );
        // A faster leader far ahead: it speeds up towards the leader's speed.
        let away = Leader {
            rear: 200.0,
            speed: 15.0,
        };
        let p = idm_follower(&s, Some(&away), &idm, 40, 0.1);
        assert!(p[39][2] > 12.0 && p[39][2] < 15.0, "{:?}", p[39]);
    }
}
