//! Gaussian mixtures over y = [y_s, y_t] (SIMP's per-area output) and their 1-D marginals and
//! conditionals, with sampling. Component parameters follow the paper's eq. 1.

use nalgebra::{Matrix2, Vector2};
use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Smallest standard deviation a component may have; keeps densities finite.
pub const MIN_SIGMA: f64 = 1e-3;
/// Largest |correlation| a component may have; keeps covariances positive definite.
pub const MAX_RHO: f64 = 0.995;

/// Raw values per 2-D component in SIMP's output: alpha logit, mu_s, mu_t, ln sigma_s,
/// ln sigma_t, atanh-space correlation.
pub const RAW_PER_COMPONENT: usize = 6;

/// One bivariate normal component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Component2 {
    /// Mixing weight.
    pub alpha: f64,
    /// Mean [y_s, y_t].
    pub mu: [f64; 2],
    /// Standard deviations [sigma_s, sigma_t].
    pub sigma: [f64; 2],
    /// Correlation of y_s and y_t.
    pub rho: f64,
}

impl Component2 {
    /// Covariance matrix.
    pub fn covariance(&self) -> Matrix2<f64> {
        let [ss, st] = self.sigma;
        Matrix2::new(ss * ss, self.rho * ss * st, self.rho * ss * st, st * st)
    }

    /// Mean and standard deviation of y_s given y_t under this component alone.
    fn conditional_s(&self, yt: f64) -> (f64, f64) {
        (
            self.mu[0] + self.rho * self.sigma[0] / self.sigma[1] * (yt - self.mu[1]),
            self.sigma[0] * (1.0 - self.rho * self.rho).sqrt(),
        )
    }

    /// Density of y_s given y_t under this component alone.
    fn conditional_pdf_s(&self, ys: f64, yt: f64) -> f64 {
        let (mu, sigma) = self.conditional_s(yt);
        normal_pdf(ys, mu, sigma)
    }

    /// Density at (ys, yt), closed form of the bivariate normal.
    pub fn density(&self, ys: f64, yt: f64) -> f64 {
        let [ss, st] = self.sigma;
        let zs = (ys - self.mu[0]) / ss;
        let zt = (yt - self.mu[1]) / st;
        let one_m = 1.0 - self.rho * self.rho;
        let q = (zs * zs - 2.0 * self.rho * zs * zt + zt * zt) / one_m;
        (-0.5 * q).exp() / (2.0 * PI * ss * st * one_m.sqrt())
    }
}

/// A mixture of bivariate normals over [y_s, y_t].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gmm2 {
    /// Components; weights sum to 1.
    pub components: Vec<Component2>,
}

/// One univariate normal component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Component1 {
    /// Mixing weight.
    pub alpha: f64,
    /// Mean.
    pub mu: f64,
    /// Standard deviation.
    pub sigma: f64,
}

/// A mixture of univariate normals (a marginal or conditional of a [`Gmm2`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gmm1 {
    /// Components; weights sum to 1.
    pub components: Vec<Component1>,
}

fn normal_pdf(x: f64, mu: f64, sigma: f64) -> f64 {
    let z = (x - mu) / sigma;
    (-0.5 * z * z).exp() / (sigma * (2.0 * PI).sqrt())
}

fn normal_cdf(x: f64, mu: f64, sigma: f64) -> f64 {
    0.5 * libm::erfc(-(x - mu) / (sigma * std::f64::consts::SQRT_2))
}

fn softmax(logits: &[f64]) -> Vec<f64> {
    let m = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.into_iter().map(|x| x / s).collect()
}

impl Gmm2 {
    /// Decodes SIMP's raw output for one area (`RAW_PER_COMPONENT` values per component):
    /// softmax of the alpha logits, exp of the log-sigmas, tanh of the correlation.
    pub fn from_raw(raw: &[f32]) -> Gmm2 {
        let m = raw.len() / RAW_PER_COMPONENT;
        let logits: Vec<f64> = (0..m).map(|k| raw[k * RAW_PER_COMPONENT] as f64).collect();
        let alpha = softmax(&logits);
        let components = (0..m)
            .map(|k| {
                let r = &raw[k * RAW_PER_COMPONENT..(k + 1) * RAW_PER_COMPONENT];
                Component2 {
                    alpha: alpha[k],
                    mu: [r[1] as f64, r[2] as f64],
                    sigma: [
                        (r[3] as f64).exp().max(MIN_SIGMA),
                        (r[4] as f64).exp().max(MIN_SIGMA),
                    ],
                    rho: (r[5] as f64).tanh().clamp(-MAX_RHO, MAX_RHO),
                }
            })
            .collect();
        Gmm2 { components }
    }

    /// Joint density p(y_s, y_t).
    pub fn density(&self, ys: f64, yt: f64) -> f64 {
        self.components
            .iter()
            .map(|c| c.alpha * c.density(ys, yt))
            .sum()
    }

    /// Marginal of y_t (the TTLC distribution).
    pub fn marginal_t(&self) -> Gmm1 {
        Gmm1 {
            components: self
                .components
                .iter()
                .map(|c| Component1 {
                    alpha: c.alpha,
                    mu: c.mu[1],
                    sigma: c.sigma[1],
                })
                .collect(),
        }
    }

    /// Marginal of y_s (where P enters, relative to the reference).
    pub fn marginal_s(&self) -> Gmm1 {
        Gmm1 {
            components: self
                .components
                .iter()
                .map(|c| Component1 {
                    alpha: c.alpha,
                    mu: c.mu[0],
                    sigma: c.sigma[0],
                })
                .collect(),
        }
    }

    /// Conditional p(y_s | y_t = t): each component's Gaussian conditional, reweighted by how
    /// well the component explains t.
    pub fn conditional_s_given_t(&self, t: f64) -> Gmm1 {
        let mut w: Vec<f64> = self
            .components
            .iter()
            .map(|c| c.alpha * normal_pdf(t, c.mu[1], c.sigma[1]))
            .collect();
        let total: f64 = w.iter().sum();
        if !(total > 0.0 && total.is_finite()) {
            let best = self.nearest_in_t(t);
            w = (0..self.components.len())
                .map(|i| if i == best { 1.0 } else { 0.0 })
                .collect();
        } else {
            w.iter_mut().for_each(|x| *x /= total);
        }
        Gmm1 {
            components: self
                .components
                .iter()
                .zip(w)
                .map(|(c, alpha)| {
                    let (mu, sigma) = c.conditional_s(t);
                    Component1 { alpha, mu, sigma }
                })
                .collect(),
        }
    }

    /// `conditional_s_given_t(t).density(s)` without building the conditional mixture: the
    /// sampler's final-state check runs it once per trajectory.
    pub fn conditional_density_s_given_t(&self, s: f64, t: f64) -> f64 {
        let mut total = 0.0;
        let mut weighted = 0.0;
        for c in &self.components {
            let w = c.alpha * normal_pdf(t, c.mu[1], c.sigma[1]);
            total += w;
            weighted += w * c.conditional_pdf_s(s, t);
        }
        if total > 0.0 && total.is_finite() {
            return weighted / total;
        }
        self.components
            .get(self.nearest_in_t(t))
            .map(|c| c.conditional_pdf_s(s, t))
            .unwrap_or(0.0)
    }

    /// The component nearest to y_t = t in standard units: what conditioning falls back to
    /// when t is so far from every component that all their weights underflow.
    fn nearest_in_t(&self, t: f64) -> usize {
        self.components
            .iter()
            .enumerate()
            .map(|(i, c)| (i, ((t - c.mu[1]) / c.sigma[1]).abs()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
            .unwrap_or(0)
    }

    /// Mean vector and covariance of the whole mixture.
    pub fn moments(&self) -> (Vector2<f64>, Matrix2<f64>) {
        let mean: Vector2<f64> = self
            .components
            .iter()
            .map(|c| Vector2::new(c.mu[0], c.mu[1]) * c.alpha)
            .sum();
        let cov = self
            .components
            .iter()
            .map(|c| {
                let d = Vector2::new(c.mu[0], c.mu[1]) - mean;
                (c.covariance() + d * d.transpose()) * c.alpha
            })
            .sum();
        (mean, cov)
    }

    /// Draws one (y_s, y_t).
    pub fn sample<R: RngExt + ?Sized>(&self, rng: &mut R) -> (f64, f64) {
        let c = &self.components[pick(rng, self.components.iter().map(|c| c.alpha))];
        let z1: f64 = rng.sample(StandardNormal);
        let z2: f64 = rng.sample(StandardNormal);
        let ys = c.mu[0] + c.sigma[0] * z1;
        let yt = c.mu[1] + c.sigma[1] * (c.rho * z1 + (1.0 - c.rho * c.rho).sqrt() * z2);
        (ys, yt)
    }
}

/// Index drawn with probability proportional to `weights`.
fn pick<R: RngExt + ?Sized>(rng: &mut R, weights: impl Iterator<Item = f64> + Clone) -> usize {
    let total: f64 = weights.clone().sum();
    let mut u = rng.random::<f64>() * total;
    let mut last = 0;
    for (i, w) in weights.enumerate() {
        last = i;
        if u < w {
            return i;
        }
        u -= w;
    }
    last
}

impl Gmm1 {
    /// Density.
    pub fn density(&self, x: f64) -> f64 {
        self.components
            .iter()
            .map(|c| c.alpha * normal_pdf(x, c.mu, c.sigma))
            .sum()
    }

    /// Cumulative distribution.
    pub fn cdf(&self, x: f64) -> f64 {
        self.components
            .iter()
            .map(|c| c.alpha * normal_cdf(x, c.mu, c.sigma))
            .sum()
    }

    /// Mean.
    pub fn mean(&self) -> f64 {
        self.components.iter().map(|c| c.alpha * c.mu).sum()
    }

    /// Standard deviation of the mixture.
    pub fn std(&self) -> f64 {
        let m = self.mean();
        self.components
            .iter()
            .map(|c| c.alpha * (c.sigma * c.sigma + (c.mu - m).powi(2)))
            .sum::<f64>()
            .sqrt()
    }

    /// The q-quantile (0 < q < 1): Newton steps on the CDF, kept inside a bracket that
    /// bisection shrinks whenever a step would leave it, to 1e-9 of the spread. Every response
    /// carries hundreds of quantiles, and plain bisection spent ~45 CDF evaluations on each.
    pub fn quantile(&self, q: f64) -> f64 {
        let lo0 = self
            .components
            .iter()
            .map(|c| c.mu - 10.0 * c.sigma)
            .fold(f64::INFINITY, f64::min);
        let hi0 = self
            .components
            .iter()
            .map(|c| c.mu + 10.0 * c.sigma)
            .fold(f64::NEG_INFINITY, f64::max);
        let tol = 1e-9 * (hi0 - lo0).max(1e-12);
        let (mut lo, mut hi) = (lo0, hi0);
        let mut x = self.mean().clamp(lo, hi);
        for _ in 0..100 {
            let f = self.cdf(x) - q;
            if f < 0.0 {
                lo = x;
            } else {
                hi = x;
            }
            let newton = x - f / self.density(x);
            let next = if newton.is_finite() && newton > lo && newton < hi {
                newton
            } else {
                0.5 * (lo + hi)
            };
            let step = (next - x).abs();
            x = next;
            if step < tol || hi - lo < tol {
                break;
            }
        }
        x
    }

    /// Draws one value.
    pub fn sample<R: RngExt + ?Sized>(&self, rng: &mut R) -> f64 {
        let c = &self.components[pick(rng, self.components.iter().map(|c| c.alpha))];
        c.mu + c.sigma * rng.sample::<f64, _>(StandardNormal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn two_component() -> Gmm2 {
        Gmm2 {
            components: vec![
                Component2 {
                    alpha: 0.3,
                    mu: [-8.0, 2.0],
                    sigma: [4.0, 0.8],
                    rho: 0.6,
                },
                Component2 {
                    alpha: 0.7,
                    mu: [5.0, 3.5],
                    sigma: [2.5, 1.2],
                    rho: -0.3,
                },
            ],
        }
    }

    /// Independent route: (2 pi)^-1 |S|^-1/2 exp(-d' S^-1 d / 2) with nalgebra's inverse.
    fn density_via_matrix(c: &Component2, y: Vector2<f64>) -> f64 {
        let s = c.covariance();
        let d = y - Vector2::new(c.mu[0], c.mu[1]);
        let q = (d.transpose() * s.try_inverse().unwrap() * d)[(0, 0)];
        (-0.5 * q).exp() / (2.0 * PI * s.determinant().sqrt())
    }

    #[test]
    fn density_matches_matrix_form() {
        let g = two_component();
        for &(ys, yt) in &[(0.0, 0.0), (-8.0, 2.0), (3.3, 4.1), (-20.0, -1.0)] {
            let want: f64 = g
                .components
                .iter()
                .map(|c| c.alpha * density_via_matrix(c, Vector2::new(ys, yt)))
                .sum();
            let got = g.density(ys, yt);
            assert!(
                (got - want).abs() <= 1e-12 * want.max(1e-300),
                "{got} vs {want}"
            );
        }
    }

    #[test]
    fn density_integrates_to_one_and_marginal_matches_integral() {
        let g = two_component();
        let (ds, dt) = (0.05, 0.02);
        let mut total = 0.0;
        let t0 = 3.0;
        let mut marg_at_t0 = 0.0;
        let mut s = -40.0;
        while s < 30.0 {
            let mut t = -4.0;
            while t < 10.0 {
                total += g.density(s, t) * ds * dt;
                t += dt;
            }
            marg_at_t0 += g.density(s, t0) * ds;
            s += ds;
        }
        assert!((total - 1.0).abs() < 1e-4, "integral {total}");
        let m = g.marginal_t().density(t0);
        assert!((marg_at_t0 - m).abs() < 1e-6, "{marg_at_t0} vs {m}");
    }

    #[test]
    fn conditional_is_joint_over_marginal() {
        let g = two_component();
        for &t in &[1.0, 2.7, 4.5] {
            let c = g.conditional_s_given_t(t);
            let pt = g.marginal_t().density(t);
            for &s in &[-10.0, 0.0, 6.0] {
                let want = g.density(s, t) / pt;
                assert!((c.density(s) - want).abs() < 1e-12, "t={t} s={s}");
            }
        }
    }

    #[test]
    fn conditional_density_matches_the_conditional_mixture() {
        let g = two_component();
        // Inside the mixture, and far enough out that every weight underflows (the fallback).
        for &t in &[1.0, 2.7, 4.5, 1e4, -1e4] {
            let c = g.conditional_s_given_t(t);
            for &s in &[-10.0, 0.0, 6.0] {
                let (a, b) = (g.conditional_density_s_given_t(s, t), c.density(s));
                assert!(
                    (a - b).abs() <= 1e-12 * b.abs().max(1e-300),
                    "t={t} s={s}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn sampling_reproduces_moments() {
        let g = two_component();
        let (mean, cov) = g.moments();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 200_000;
        let xs: Vec<(f64, f64)> = (0..n).map(|_| g.sample(&mut rng)).collect();
        let ms = xs.iter().map(|x| x.0).sum::<f64>() / n as f64;
        let mt = xs.iter().map(|x| x.1).sum::<f64>() / n as f64;
        let cst = xs.iter().map(|x| (x.0 - ms) * (x.1 - mt)).sum::<f64>() / n as f64;
        assert!((ms - mean[0]).abs() < 0.05 && (mt - mean[1]).abs() < 0.01);
        assert!((cst - cov[(0, 1)]).abs() < 0.1, "{cst} vs {}", cov[(0, 1)]);
        // 1-D sampling of the marginal.
        let mt1 = (0..n).map(|_| g.marginal_t().sample(&mut rng)).sum::<f64>() / n as f64;
        assert!((mt1 - g.marginal_t().mean()).abs() < 0.01);
    }

    #[test]
    fn quantile_of_separated_modes_matches_bisection() {
        // Two narrow modes 20 sigma apart: the density between them is ~0, where a bare Newton
        // step would fly off; the bracket must hold it.
        let g = Gmm1 {
            components: vec![
                Component1 {
                    alpha: 0.4,
                    mu: -10.0,
                    sigma: 0.5,
                },
                Component1 {
                    alpha: 0.6,
                    mu: 10.0,
                    sigma: 0.5,
                },
            ],
        };
        for q in [1e-6, 0.1, 0.3999, 0.4, 0.4001, 0.5, 0.9, 1.0 - 1e-6] {
            let (mut lo, mut hi) = (-50.0, 50.0);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if g.cdf(mid) < q {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let x = g.quantile(q);
            assert!((x - lo).abs() < 1e-6, "q {q}: {x} vs bisection {lo}");
        }
    }

    #[test]
    fn quantile_inverts_cdf_and_median_of_symmetric_is_mean() {
        let g = two_component().marginal_t();
        for q in [0.05, 0.5, 0.9] {
            assert!((g.cdf(g.quantile(q)) - q).abs() < 1e-8);
        }
        let single = Gmm1 {
            components: vec![Component1 {
                alpha: 1.0,
                mu: 2.0,
                sigma: 0.5,
            }],
        };
        assert!((single.quantile(0.5) - 2.0).abs() < 1e-8);
        // 1.6449 sigma is the 95 % point of a normal.
        assert!((single.quantile(0.95) - (2.0 + 0.5 * 1.644_853_6)).abs() < 1e-6);
    }

    #[test]
    fn from_raw_applies_the_transforms() {
        let raw = [
            0.0f32,
            1.0,
            2.0,
            0.0,
            (0.5f32).ln(),
            0.0,
            0.0,
            -1.0,
            3.0,
            1.0,
            0.0,
            100.0,
        ];
        let g = Gmm2::from_raw(&raw);
        assert_eq!(g.components.len(), 2);
        assert!((g.components[0].alpha - 0.5).abs() < 1e-12);
        assert!((g.components[0].sigma[1] - 0.5).abs() < 1e-6);
        assert!((g.components[1].sigma[0] - 1f64.exp()).abs() < 1e-6);
        assert_eq!(g.components[1].rho, MAX_RHO);
    }
}
