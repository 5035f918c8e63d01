//! Tracks recorded at another rate, brought to the models' 10 Hz (the NGSIM frame): highD's
//! 25 Hz rows and CommonRoad's 0.1-0.2 s states.

use scenecast_core::sampler::DT;

/// One recorded state kept for interpolation: (time s, then four quantities interpolated
/// linearly, e.g. longitudinal position, lateral position, speed, acceleration).
pub type Sample = (f64, f64, f64, f64, f64);

/// Linear interpolation of samples sorted by time at every 0.1 s step inside their span:
/// (NGSIM frame, sample). A step whose neighbouring samples are more than `max_gap` s apart is
/// left out (a track that vanished and came back), `f64::INFINITY` bridges every gap.
pub fn to_frames(samples: &[Sample], max_gap: f64) -> Vec<(i64, Sample)> {
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return vec![];
    };
    let k0 = (first.0 / DT - 1e-6).ceil() as i64;
    let k1 = (last.0 / DT + 1e-6).floor() as i64;
    let mut out = Vec::new();
    let mut j = 0;
    for k in k0..=k1 {
        let t = k as f64 * DT;
        while j + 1 < samples.len() && samples[j + 1].0 < t - 1e-6 {
            j += 1;
        }
        let a = samples[j];
        let b = samples[(j + 1).min(samples.len() - 1)];
        // A step on a recorded state takes it as it is, whatever the gap before or after.
        if let Some(on) = [a, b].into_iter().find(|s| (t - s.0).abs() <= 1e-6) {
            out.push((k, on));
            continue;
        }
        if b.0 - a.0 > max_gap || b.0 <= a.0 {
            continue;
        }
        let u = ((t - a.0) / (b.0 - a.0)).clamp(0.0, 1.0);
        let lerp = |p: f64, q: f64| p + (q - p) * u;
        out.push((
            k,
            (
                t,
                lerp(a.1, b.1),
                lerp(a.2, b.2),
                lerp(a.3, b.3),
                lerp(a.4, b.4),
            ),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_by_hand() {
        // 25 Hz rows of a vehicle moving at 10 m/s from 0.04 s: the 10 Hz steps inside are
        // 0.1 .. 0.3 s, at 1, 2, 3 m.
        let rows: Vec<Sample> = (1..=8)
            .map(|f| {
                let t = f as f64 * 0.04;
                (t, 10.0 * t, 1.0, 10.0, 0.0)
            })
            .collect();
        let r = to_frames(&rows, f64::INFINITY);
        assert_eq!(r.iter().map(|x| x.0).collect::<Vec<_>>(), vec![1, 2, 3]);
        for (k, s) in &r {
            assert!((s.1 - *k as f64).abs() < 1e-9, "{k}: {}", s.1);
        }
        // Two stretches 1 s apart: no frame is made up in the gap unless it is bridged.
        let gap = [
            (0.0, 0.0, 0.0, 0.0, 0.0),
            (0.2, 2.0, 0.0, 0.0, 0.0),
            (1.2, 12.0, 0.0, 0.0, 0.0),
        ];
        let frames = |max_gap| {
            to_frames(&gap, max_gap)
                .iter()
                .map(|x| x.0)
                .collect::<Vec<_>>()
        };
        assert_eq!(frames(0.5), vec![0, 1, 2, 12]);
        assert_eq!(frames(f64::INFINITY), (0..=12).collect::<Vec<_>>());
    }
}
