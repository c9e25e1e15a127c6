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

impl Camera {
    /// A camera at `origin` looking at `target`, `up` giving the vertical, `fov_x_deg` the horizontal
    /// field of view in degrees. The caller checks the arguments (see [`crate::scene`]): distinct
    /// origin and target, `up` not parallel to the view, `0 < fov < 180`, non-zero size.
    pub fn new(
        origin: Vec3,
        target: Vec3,
        up: Vec3,
        fov_x_deg: f32,
        width: u32,
        height: u32,
    ) -> Camera {
        let forward = (target - origin).normalize();
        let right = forward.cross(up).normalize();
        let up = right.cross(forward);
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
}
