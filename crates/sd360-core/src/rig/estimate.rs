//! The bottom camera's rotation from matched bearings, with the baseline on the top camera's `z`
//! axis. Then the epipolar plane of a top ray `f` holds `z` and `f`, and the bottom ray turned into
//! the top frame, `g = M·f_b`, must lie in it: the residual is `n·g` with `n = z × f / |z × f|`,
//! the sine of `g`'s angle off the plane. It is linear in a small rotation `ω` applied after `M`
//! (`n·(ω × g) = ω·(g × n)`), so each step is a 3x3 least-squares solve. Fixing the axis keeps the
//! problem well conditioned: with a 20 cm baseline the translation direction itself is poorly
//! determined (SPEC section 7), the rotation is not.

use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// Largest sensitivity of an angle to the matches' residuals that still counts as determined
/// (20: the matches' rays reach about 3° off the horizon on average).
const MAX_CONDITIONING: f64 = 20.0;

/// One match: the same scene point's ray in the top camera's frame and in the bottom camera's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bearing {
    pub top: DVec3,
    pub bottom: DVec3,
}

/// How the rotation is found.
#[derive(Debug, Clone, Copy)]
pub struct RobustParams {
    /// Residual (radians off the epipolar plane) under which a match counts as an inlier.
    pub inlier_threshold: f64,
    /// RANSAC samples of three matches.
    pub iterations: usize,
    pub seed: u64,
}

/// The estimate and how well the matches support it.
#[derive(Debug, Clone)]
pub struct RotationFit {
    /// Bottom-camera rays into the top camera's frame.
    pub bottom_to_top: DMat3,
    /// Which matches were inliers.
    pub inliers: Vec<bool>,
    /// Root mean square residual of the inliers, radians.
    pub rms: f64,
    /// One standard deviation of the rotation about the top frame's x, y, z axes, radians (from
    /// the inliers' residual spread and the geometry of their rays).
    pub sigma: DVec3,
}

impl RotationFit {
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

/// The epipolar residual of one match under `m`, and its gradient in a small rotation after `m`;
/// `None` for a top ray too close to a pole to have an epipolar plane, or a bottom ray turned to
/// the opposite longitude.
#[inline]
fn residual(m: DMat3, b: &Bearing) -> Option<(f64, DVec3)> {
    let across = DVec3::Z.cross(b.top);
    let len = across.length();
    if len < 1e-3 {
        return None;
    }
    let n = across / len;
    let g = m * b.bottom;
    // Same half-plane: the horizontal parts point the same way.
    if g.x * b.top.x + g.y * b.top.y <= 0.0 {
        return None;
    }
    Some((n.dot(g), g.cross(n)))
}

/// The epipolar residual alone (radians, signed), as the fit measures it.
pub(super) fn epipolar_residual(m: DMat3, b: &Bearing) -> Option<f64> {
    residual(m, b).map(|(r, _)| r)
}

/// Gauss-Newton on the given matches with weights from `weight(residual)`; returns the rotation
/// and the normal matrix of its last step (None when the matches do not fix all three angles).
fn refine<'a>(
    mut m: DMat3,
    matches: impl Iterator<Item = &'a Bearing> + Clone,
    weight: impl Fn(f64) -> f64,
    steps: usize,
) -> Option<(DMat3, DMat3)> {
    let mut normal = DMat3::ZERO;
    for _ in 0..steps {
        normal = DMat3::ZERO;
        let mut rhs = DVec3::ZERO;
        for b in matches.clone() {
            let Some((r, j)) = residual(m, b) else { continue };
            let w = weight(r);
            if w == 0.0 {
                continue;
            }
            normal += outer(j, j * w);
            rhs += j * (w * r);
        }
        if normal.determinant().abs() < 1e-18 {
            return None;
        }
        let omega = -(normal.inverse() * rhs);
        let angle = omega.length();
        if angle > 0.0 {
            m = DMat3::from_axis_angle(omega / angle, angle) * m;
        }
        if angle < 1e-12 {
            break;
        }
    }
    Some((orthonormalise(m), normal))
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// The nearest rotation (Gram-Schmidt is enough after small steps).
fn orthonormalise(m: DMat3) -> DMat3 {
    let x = m.x_axis.normalize();
    let y = (m.y_axis - x * x.dot(m.y_axis)).normalize();
    DMat3::from_cols(x, y, x.cross(y))
}

/// RANSAC over samples of three matches (each solved from `start` by Gauss-Newton), then an
/// iteratively reweighted refinement on the inliers. `None` when no sample fixes the rotation.
pub fn estimate_rotation(matches: &[Bearing], start: DMat3, p: &RobustParams) -> Option<RotationFit> {
    if matches.len() < 3 {
        return None;
    }
    let t = p.inlier_threshold;
    let mut rng = Pcg64::seed_from_u64(p.seed);
    let score = |m: DMat3| -> f64 {
        // MSAC: inliers cost their squared residual, outliers the threshold's.
        matches
            .iter()
            .map(|b| residual(m, b).map_or(t * t, |(r, _)| (r * r).min(t * t)))
            .sum()
    };
    let mut best = (score(start), start);
    for _ in 0..p.iterations {
        let idx: [usize; 3] = std::array::from_fn(|_| rng.random_range(0..matches.len()));
        if idx[0] == idx[1] || idx[1] == idx[2] || idx[0] == idx[2] {
            continue;
        }
        let sample = idx.iter().map(|&i| &matches[i]);
        let Some((m, _)) = refine(start, sample, |_| 1.0, 4) else { continue };
        let s = score(m);
        if s < best.0 {
            best = (s, m);
        }
    }
    let mut m = best.1;
    // Huber weights on the inliers of the current estimate; the threshold tightens the set as the
    // estimate improves.
    let huber = t / 3.0;
    let mut normal = DMat3::ZERO;
    for _ in 0..5 {
        let current = m;
        let inliers = matches.iter().filter(|b| residual(current, b).is_some_and(|(r, _)| r.abs() < t));
        let (next, n) = refine(m, inliers, |r| if r.abs() <= huber { 1.0 } else { huber / r.abs() }, 10)?;
        m = next;
        normal = n;
    }
    let inliers: Vec<bool> = matches.iter().map(|b| residual(m, b).is_some_and(|(r, _)| r.abs() < t)).collect();
    let residuals: Vec<f64> = matches
        .iter()
        .zip(&inliers)
        .filter(|(_, &i)| i)
        .filter_map(|(b, _)| residual(m, b).map(|(r, _)| r))
        .collect();
    let n = residuals.len();
    if n < 4 {
        return None;
    }
    // How much one radian of residual per match moves the worst-determined angle: about
    // 1/rms(sin latitude) for the tilts, so matches near the horizon alone leave the tilt open.
    let inverse = normal.inverse();
    let worst = inverse.x_axis.x.max(inverse.y_axis.y).max(inverse.z_axis.z);
    if !(worst * n as f64).is_finite() || (worst * n as f64).sqrt() > MAX_CONDITIONING {
        return None;
    }
    let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
    let cov = inverse * (rms * rms * n as f64 / (n - 3) as f64);
    let sigma = DVec3::new(cov.x_axis.x, cov.y_axis.y, cov.z_axis.z).max(DVec3::ZERO).to_array().map(f64::sqrt);
    Some(RotationFit { bottom_to_top: m, inliers, rms, sigma: DVec3::from_array(sigma) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ray_from_angles;
    use crate::rig::rotation_angle;

    /// Matches of random scene points 1-10 m away seen by a rig with the bottom camera 0.2 m below
    /// the top one and turned by `m` (bottom rays into the top frame), with angular noise.
    fn synthetic(m: DMat3, count: usize, noise: f64, outliers: usize, seed: u64) -> Vec<Bearing> {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut out = Vec::new();
        let jitter = |rng: &mut Pcg64, v: DVec3| {
            let e = DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            (v + e * noise).normalize()
        };
        for i in 0..count + outliers {
            let lat: f64 = rng.random_range(-1.2..1.2);
            let lon: f64 = rng.random_range(-3.1..3.1);
            let point = ray_from_angles(lat, lon) * rng.random_range(1.0..10.0);
            let top = jitter(&mut rng, point.normalize());
            let in_bottom = m.transpose() * (point + DVec3::Z * 0.2);
            let mut bottom = jitter(&mut rng, in_bottom.normalize());
            if i >= count {
                // A wrong match: a ray a few degrees to the side.
                bottom = DMat3::from_rotation_z(rng.random_range(0.03..0.2)) * bottom;
            }
            out.push(Bearing { top, bottom });
        }
        out
    }

    fn params() -> RobustParams {
        RobustParams { inlier_threshold: 0.01, iterations: 300, seed: 1 }
    }

    #[test]
    fn recovers_the_rotation_through_noise_and_outliers() {
        let truth = crate::rig::from_euler_zyx(0.06, 0.012, -0.008);
        let matches = synthetic(truth, 300, 0.002, 100, 7);
        let fit = estimate_rotation(&matches, DMat3::IDENTITY, &params()).unwrap();
        let err = rotation_angle(fit.bottom_to_top * truth.transpose());
        assert!(err.to_degrees() < 0.02, "error {}°", err.to_degrees());
        assert!(fit.inliers[..300].iter().filter(|&&i| i).count() > 280);
        assert!(fit.inliers[300..].iter().filter(|&&i| i).count() < 15);
        // The reported uncertainty is of the size of the error (not 0, not huge).
        let s = fit.sigma.length().to_degrees();
        assert!(s > 1e-4 && s < 0.05, "sigma {s}°");
    }

    #[test]
    fn exact_matches_give_the_exact_rotation() {
        let truth = crate::rig::from_euler_zyx(-0.03, 0.005, 0.009);
        let matches = synthetic(truth, 50, 0.0, 0, 3);
        let fit = estimate_rotation(&matches, DMat3::IDENTITY, &params()).unwrap();
        assert!(rotation_angle(fit.bottom_to_top * truth.transpose()) < 1e-9);
        assert!(fit.rms < 1e-9);
    }

    #[test]
    fn matches_on_the_horizon_alone_do_not_fix_the_tilt() {
        // Points on the horizon constrain the turn about z only.
        let matches: Vec<Bearing> = (0..40)
            .map(|i| {
                let lon = i as f64 * 0.15;
                let top = ray_from_angles(0.0, lon);
                let bottom = (top * 5.0 + DVec3::Z * 0.2).normalize();
                Bearing { top, bottom }
            })
            .collect();
        assert!(estimate_rotation(&matches, DMat3::IDENTITY, &params()).is_none());
    }
}
