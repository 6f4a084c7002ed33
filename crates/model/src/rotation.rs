//! Rotations by Z-Y-X Euler angles (yaw ψ, pitch θ, roll φ).

use nalgebra::{Matrix3, Vector3};

/// Body → world rotation `R = R_z(ψ) R_y(θ) R_x(φ)`, (3.2).
///
/// ```text
///     ⎡ cψcθ   cψsθsφ − cφsψ   sψsφ + cψcφsθ ⎤
/// R = ⎢ cθsψ   cψcφ + sψsθsφ   cφsψsθ − cψsφ ⎥
///     ⎣ −sθ    cθsφ            cθcφ          ⎦
/// ```
///
/// The payload's (3.25) is printed with the form of a Z-Y-Z matrix although it is called Z-Y-X;
/// this crate uses (3.2) for the vehicles and for the payload alike (see `docs/deviations.md`).
pub fn zyx(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let (sf, cf) = (libm::sin(roll), libm::cos(roll));
    let (st, ct) = (libm::sin(pitch), libm::cos(pitch));
    let (sp, cp) = (libm::sin(yaw), libm::cos(yaw));
    Matrix3::new(
        cp * ct,
        cp * st * sf - cf * sp,
        sp * sf + cp * cf * st,
        ct * sp,
        cp * cf + sp * st * sf,
        cf * sp * st - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    )
}

/// Third column of [`zyx`]: the body z axis (thrust direction) in the world frame, `R e₃`.
pub fn zyx_thrust_axis(roll: f64, pitch: f64, yaw: f64) -> Vector3<f64> {
    let (sf, cf) = (libm::sin(roll), libm::cos(roll));
    let (st, ct) = (libm::sin(pitch), libm::cos(pitch));
    let (sp, cp) = (libm::sin(yaw), libm::cos(yaw));
    Vector3::new(sp * sf + cp * cf * st, cf * sp * st - cp * sf, ct * cf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn zyx_is_the_product_of_elementary_rotations_and_orthonormal() {
        let (roll, pitch, yaw) = (0.3, -0.7, 2.1);
        let rx = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        let ry = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), pitch);
        let rz = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let expected = (rz * ry * rx).into_inner();
        let r = zyx(roll, pitch, yaw);
        assert_relative_eq!(r, expected, epsilon = 1e-12);
        assert_relative_eq!(r.transpose() * r, Matrix3::identity(), epsilon = 1e-12);
        assert_relative_eq!(
            zyx_thrust_axis(roll, pitch, yaw),
            r.column(2).into_owned(),
            epsilon = 1e-12
        );
    }
}
