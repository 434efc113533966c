//! A planar rigid fit of body-frame marker corners to their floor-plane positions.

/// A simulator's pose on the floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanarPose {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from floor x, in (-pi, pi].
    pub heading_rad: f64,
}

/// The result of fitting one simulator's corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseFit {
    /// The best pose.
    pub pose: PlanarPose,
    /// RMS distance of the fitted corners from the measured ones, m.
    pub residual_m: f64,
    /// One-sigma position uncertainty per axis, m.
    pub sigma_position_m: f64,
    /// One-sigma heading uncertainty, rad.
    pub sigma_heading_rad: f64,
}

/// Fit `floor = R(heading) body + t` in the least-squares sense over matched points.
/// `sigma_point_m` is the one-sigma error of one measured point. `None` for fewer than two
/// points or points that do not fix a heading.
pub fn fit_planar(pairs: &[([f64; 2], [f64; 2])], sigma_point_m: f64) -> Option<PoseFit> {
    if pairs.len() < 2 {
        return None;
    }
    let n = pairs.len() as f64;
    let (mut bx, mut by, mut fx, mut fy) = (0.0, 0.0, 0.0, 0.0);
    for (b, f) in pairs {
        bx += b[0];
        by += b[1];
        fx += f[0];
        fy += f[1];
    }
    let (bx, by, fx, fy) = (bx / n, by / n, fx / n, fy / n);
    let (mut dot, mut cross, mut spread) = (0.0, 0.0, 0.0);
    for (b, f) in pairs {
        let (px, py) = (b[0] - bx, b[1] - by);
        let (qx, qy) = (f[0] - fx, f[1] - fy);
        dot += px * qx + py * qy;
        cross += px * qy - py * qx;
        spread += px * px + py * py;
    }
    if spread < 1e-12 || !(dot.is_finite() && cross.is_finite()) {
        return None;
    }
    let heading = cross.atan2(dot);
    let (s, c) = heading.sin_cos();
    let tx = fx - (c * bx - s * by);
    let ty = fy - (s * bx + c * by);
    let sq: f64 = pairs
        .iter()
        .map(|(b, f)| {
            let ex = c * b[0] - s * b[1] + tx - f[0];
            let ey = s * b[0] + c * b[1] + ty - f[1];
            ex * ex + ey * ey
        })
        .sum();
    Some(PoseFit {
        pose: PlanarPose {
            // The pose is the body origin: R * 0 + t.
            x_m: tx,
            y_m: ty,
            heading_rad: heading,
        },
        residual_m: (sq / n).sqrt(),
        sigma_position_m: sigma_point_m / n.sqrt(),
        sigma_heading_rad: sigma_point_m / spread.sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_rotated_translated_square() {
        let body = [
            [0.1, 0.1],
            [-0.1, 0.1],
            [-0.1, -0.1],
            [0.1, -0.1],
            [0.2, 0.0],
        ];
        let (h, t) = (2.5f64, [3.0, 1.2]);
        let pairs: Vec<_> = body
            .iter()
            .map(|b| {
                let f = [
                    h.cos() * b[0] - h.sin() * b[1] + t[0],
                    h.sin() * b[0] + h.cos() * b[1] + t[1],
                ];
                (*b, f)
            })
            .collect();
        let fit = fit_planar(&pairs, 0.001).expect("fits");
        assert!((fit.pose.x_m - 3.0).abs() < 1e-12 && (fit.pose.y_m - 1.2).abs() < 1e-12);
        assert!((fit.pose.heading_rad - 2.5).abs() < 1e-12);
        assert!(fit.residual_m < 1e-12);
    }

    #[test]
    fn degenerate_input_gives_no_pose() {
        assert!(fit_planar(&[([0.0, 0.0], [1.0, 1.0])], 0.001).is_none());
        assert!(fit_planar(&[([0.0, 0.0], [1.0, 1.0]); 4], 0.001).is_none());
        assert!(
            fit_planar(
                &[([0.0, 0.0], [f64::NAN, 1.0]), ([1.0, 0.0], [1.0, 1.0])],
                0.001
            )
            .is_none()
        );
    }
}
