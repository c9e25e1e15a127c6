//! A pinhole camera.
//!
//! Film coordinates are in pixels: `x` to the right in `[0, width]`, `y` down in `[0, height]`;
//! pixel `(i, j)` (column `i`, row `j`) covers `[i, i + 1] x [j, j + 1]`, i.e.
//! `[i/W, (i+1)/W] x [j/H, (j+1)/H]` of the normalized film.

use glam::Vec3;

#[derive(Clone, Debug)]
pub struct Camera {
    origin: Vec3,
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    /// `tan(fov_x / 2)` and the same scaled by the aspect ratio.
    half_w: f32,
    half_h: f32,
    width: u32,
    height: u32,
}

/// Why [`Camera::checked`] refused its arguments: the scene key to blame and the reason.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraError {
    pub key: &'static str,
    pub reason: String,
}

fn camera_error(key: &'static str, reason: impl Into<String>) -> CameraError {
    CameraError {
        key,
        reason: reason.into(),
    }
}

/// `v / |v|` computed without overflow or underflow (scaled by its largest component first), or
/// `None` for a zero or non-finite `v`.
fn unit(v: Vec3) -> Option<Vec3> {
    let m = v.abs().max_element();
    if !(m > 0.0 && m.is_finite()) {
        return None;
    }
    let u = (v / m).normalize();
    u.is_finite().then_some(u)
}

/// The unit view direction and the film's right and up axes: plain `normalize` (what cameras
/// have always been built with), and where that overflows or underflows (a view vector of
/// `1e30`), the same vectors scaled by their largest component first.
fn frame(view: Vec3, up: Vec3) -> (Vec3, Vec3, Vec3) {
    // A length that overflows makes `normalize` return zero; one that underflows, NaN.
    let fine = |v: &Vec3| v.is_finite() && v.length_squared() > 0.5;
    let forward = Some(view.normalize())
        .filter(fine)
        .or_else(|| unit(view))
        .unwrap_or(Vec3::NAN);
    let side = forward.cross(up);
    let right = Some(side.normalize())
        .filter(fine)
        .or_else(|| unit(forward.cross(unit(up).unwrap_or(Vec3::NAN))))
        .unwrap_or(Vec3::NAN);
    (forward, right, right.cross(forward))
}

impl Camera {
    /// A camera at `origin` looking at `target`, `up` giving the vertical, `fov_x_deg` the horizontal
    /// field of view in degrees. The arguments are not checked (see [`Camera::checked`]).
    pub fn new(
        origin: Vec3,
        target: Vec3,
        up: Vec3,
        fov_x_deg: f32,
        width: u32,
        height: u32,
    ) -> Camera {
        let (forward, right, up) = frame(target - origin, up);
        let half_w = (0.5 * fov_x_deg.to_radians()).tan();
        let half_h = half_w * height as f32 / width as f32;
        Camera {
            origin,
            forward,
            right,
            up,
            half_w,
            half_h,
            width,
            height,
        }
    }

    /// [`Camera::new`] with every argument and every derived quantity checked: finite inputs,
    /// a view vector `target - origin` that is finite and not zero, an `up` that is neither zero
    /// nor parallel to it, `0 < fov < 180` with a finite, positive film, a non-zero size, and
    /// finite unit axes and corner rays. The error names the scene key to blame.
    pub fn checked(
        origin: Vec3,
        target: Vec3,
        up: Vec3,
        fov_x_deg: f32,
        width: u32,
        height: u32,
    ) -> Result<Camera, CameraError> {
        for (key, v) in [
            ("camera.origin", origin),
            ("camera.target", target),
            ("camera.up", up),
        ] {
            if !v.is_finite() {
                return Err(camera_error(
                    key,
                    format!("{:?}: must be finite", v.to_array()),
                ));
            }
        }
        let view = target - origin;
        if !view.is_finite() {
            return Err(camera_error(
                "camera.target",
                format!(
                    "the view vector target - origin overflows f32 ({:?})",
                    view.to_array()
                ),
            ));
        }
        let forward = unit(view)
            .ok_or_else(|| camera_error("camera.target", "must differ from camera.origin"))?;
        let up_unit = unit(up).ok_or_else(|| camera_error("camera.up", "must not be zero"))?;
        if forward.cross(up_unit).length() <= 1e-6 {
            return Err(camera_error(
                "camera.up",
                "must not be parallel to the view direction",
            ));
        }
        if !(fov_x_deg > 0.0 && fov_x_deg < 180.0) {
            return Err(camera_error(
                "camera.fov",
                format!("{fov_x_deg}: must be in (0, 180) degrees"),
            ));
        }
        if width == 0 || height == 0 {
            return Err(camera_error("camera.width", "the image must not be empty"));
        }
        let cam = Camera::new(origin, target, up, fov_x_deg, width, height);
        let is_unit = |v: Vec3| v.is_finite() && (v.length() - 1.0).abs() < 1e-3;
        if !(is_unit(cam.forward) && is_unit(cam.right) && is_unit(cam.up)) {
            return Err(camera_error(
                "camera.up",
                format!(
                    "the camera's axes are not finite (forward {}, right {}, up {})",
                    cam.forward, cam.right, cam.up
                ),
            ));
        }
        let film = |v: f32| v > 0.0 && v.is_finite();
        if !(film(cam.half_w) && film(cam.half_h)) {
            return Err(camera_error(
                "camera.fov",
                format!("{fov_x_deg}: too close to 180 degrees (the film is not finite)"),
            ));
        }
        let (w, h) = (width as f32, height as f32);
        for (x, y) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
            let d = cam.direction(x, y);
            if !is_unit(d) {
                return Err(camera_error(
                    "camera.fov",
                    format!("{fov_x_deg}: the ray through film corner ({x}, {y}) is {d}"),
                ));
            }
        }
        Ok(cam)
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    #[inline]
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// The unit direction of the primary ray through film point `(x, y)` (pixels, y down).
    #[inline]
    pub fn direction(&self, x: f32, y: f32) -> Vec3 {
        let sx = 2.0 * x / self.width as f32 - 1.0;
        let sy = 1.0 - 2.0 * y / self.height as f32;
        (self.forward + self.right * (sx * self.half_w) + self.up * (sy * self.half_h)).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn film_axes_point_right_and_down() {
        let c = Camera::new(Vec3::ZERO, -Vec3::Z, Vec3::Y, 90.0, 200, 100);
        assert!((c.direction(100.0, 50.0) - -Vec3::Z).length() < 1e-6);
        let right = c.direction(200.0, 50.0);
        assert!((right - Vec3::new(1.0, 0.0, -1.0).normalize()).length() < 1e-6);
        let bottom = c.direction(100.0, 100.0);
        assert!(bottom.y < 0.0 && bottom.x.abs() < 1e-6);
        // Vertical half-angle follows the aspect ratio: tan = 0.5.
        assert!((bottom.y / bottom.z - 0.5).abs() < 1e-6);
    }

    /// For ordinary arguments the checked camera is the plain one, bit for bit (images of
    /// ordinary scenes do not change).
    #[test]
    fn checked_is_the_plain_camera_bit_for_bit() {
        for (o, t, up, fov, w, h) in [
            (
                Vec3::new(0.0, 1.6, 6.4),
                Vec3::new(0.0, 0.5, 0.0),
                Vec3::Y,
                40.0,
                320,
                240,
            ),
            (Vec3::ZERO, -Vec3::Z, Vec3::Y, 90.0, 200, 100),
            (
                Vec3::splat(1e6),
                Vec3::new(3.0, -2.0, 1e6),
                Vec3::new(0.1, 1.0, 0.0),
                10.0,
                7,
                5,
            ),
        ] {
            let b = Camera::checked(o, t, up, fov, w, h).unwrap();
            // What `new` computed before it fell back to scaled vectors.
            let forward = (t - o).normalize();
            let right = forward.cross(up).normalize();
            assert_eq!(
                (b.forward, b.right, b.up),
                (forward, right, right.cross(forward))
            );
            assert_eq!(b.half_w, (0.5 * fov.to_radians()).tan());
        }
    }

    /// Overflowing views are refused with their cause, never a NaN camera: a view vector past
    /// f32 (`-3e38` to `3e38`), a view whose length overflows (`1e30`: before, this was blamed on
    /// `up`), a huge `up`, and fields of view out of range.
    #[test]
    fn overflowing_cameras_are_refused_with_their_cause() {
        let e = |o: Vec3, t: Vec3, up: Vec3, fov: f32| Camera::checked(o, t, up, fov, 16, 12);
        let err = e(
            Vec3::new(-3e38, 1.0, 0.0),
            Vec3::new(3e38, 1.0, 0.0),
            Vec3::Y,
            45.0,
        )
        .unwrap_err();
        assert_eq!(err.key, "camera.target");
        assert!(err.reason.contains("overflows"), "{err:?}");
        // |view| = 1e30 overflows in `length`; scaled first, it is a fine camera.
        let far = e(Vec3::new(1e30, 0.0, 0.0), Vec3::ZERO, Vec3::Y, 45.0).unwrap();
        assert!((far.direction(8.0, 6.0) - -Vec3::X).length() < 1e-6);
        let big_up = e(Vec3::ZERO, -Vec3::Z, Vec3::new(0.0, 3e38, 0.0), 45.0).unwrap();
        assert!(big_up.direction(0.0, 0.0).is_finite());
        let err = e(Vec3::ZERO, -Vec3::Z, Vec3::new(0.0, 0.0, 3e38), 45.0).unwrap_err();
        assert_eq!(err.key, "camera.up");
        assert!(err.reason.contains("parallel"), "{err:?}");
        let err = e(Vec3::ZERO, -Vec3::Z, Vec3::ZERO, 45.0).unwrap_err();
        assert_eq!(err.key, "camera.up");
        let err = e(Vec3::ZERO, Vec3::splat(1e-38), Vec3::Y, 45.0).unwrap();
        assert!(err.direction(8.0, 6.0).is_finite());
        let err = e(Vec3::ONE, Vec3::ONE, Vec3::Y, 45.0).unwrap_err();
        assert_eq!(err.key, "camera.target");
        let wide = e(Vec3::ZERO, -Vec3::Z, Vec3::Y, 179.99998).unwrap();
        assert!(wide.direction(0.0, 0.0).is_finite());
        for fov in [f32::NAN, 180.0, 0.0, -1.0] {
            let err = e(Vec3::ZERO, -Vec3::Z, Vec3::Y, fov).unwrap_err();
            assert_eq!(err.key, "camera.fov", "{fov}");
        }
    }
}
