//! The unicycle model, discretised exactly for inputs held constant over a step, and
//! its Jacobians.
//!
//! The prediction state is `z = (x, y, yaw, v_last, ω_last)`: the pose plus the input
//! applied over the previous step, so that rate limits and rate costs are bounds and
//! costs on the decision `Δ = u − u_last` and input bounds are bounds on the state.

use nalgebra::{RealField, SMatrix, SVector};

/// Number of prediction-state components: x, y, yaw, last v, last ω.
pub const NX: usize = 5;
/// Number of decision components per step: the changes of v and ω.
pub const NU: usize = 2;

/// A prediction state `(x, y, yaw, v_last, ω_last)`.
pub type StateVec<T> = SVector<T, NX>;
/// A decision `(Δv, Δω)` or an input `(v, ω)`.
pub type InputVec<T> = SVector<T, NU>;
/// The state Jacobian of one step.
pub type MatA<T> = SMatrix<T, NX, NX>;
/// The decision Jacobian of one step.
pub type MatB<T> = SMatrix<T, NX, NU>;

/// Converts an `f32` constant into the solver's scalar.
#[inline]
pub(crate) fn cst<T: RealField + Copy>(x: f32) -> T {
    nalgebra::convert(f64::from(x))
}

/// `sin(a)/a` and its derivative, accurate near zero in f32 and f64.
#[inline]
fn sinc_and_derivative<T: RealField + Copy>(a: T) -> (T, T) {
    let a2 = a * a;
    if a.abs() < cst(0.5) {
        // Taylor series; the first neglected terms are below 2e-7 relative at |a| = 0.5.
        let s = T::one() - a2 / cst(6.0) + a2 * a2 / cst(120.0) - a2 * a2 * a2 / cst(5040.0);
        let ds = a
            * (-T::one() / cst(3.0) + a2 / cst(30.0) - a2 * a2 / cst(840.0)
                + a2 * a2 * a2 / cst(45360.0));
        (s, ds)
    } else {
        let (sa, ca) = a.sin_cos();
        (sa / a, (a * ca - sa) / a2)
    }
}

/// One step of the unicycle from state `z` with input `u = (v, ω)` held for `dt`:
/// the exact solution of ẋ = v cos yaw, ẏ = v sin yaw, yaw' = ω.
///
/// The chord of the arc has length `v·dt·sinc(ω·dt/2)` and direction `yaw + ω·dt/2`.
#[inline]
pub fn step<T: RealField + Copy>(z: &StateVec<T>, u: &InputVec<T>, dt: T) -> StateVec<T> {
    let half = dt * cst(0.5);
    let a = u[1] * half;
    let (s, _) = sinc_and_derivative(a);
    let len = u[0] * dt * s;
    let (sp, cp) = (z[2] + a).sin_cos();
    StateVec::<T>::new(
        z[0] + len * cp,
        z[1] + len * sp,
        z[2] + u[1] * dt,
        u[0],
        u[1],
    )
}

/// The step and its Jacobians with respect to the state `z` and the decision `Δ`
/// (the input is `u = z[3..5] + Δ`): returns `(z⁺, A, B)`.
#[inline]
pub fn step_jacobians<T: RealField + Copy>(
    z: &StateVec<T>,
    delta: &InputVec<T>,
    dt: T,
) -> (StateVec<T>, MatA<T>, MatB<T>) {
    let u = InputVec::<T>::new(z[3] + delta[0], z[4] + delta[1]);
    let half = dt * cst(0.5);
    let a = u[1] * half;
    let (s, ds) = sinc_and_derivative(a);
    let len = u[0] * dt * s;
    let (sp, cp) = (z[2] + a).sin_cos();
    let next = StateVec::<T>::new(
        z[0] + len * cp,
        z[1] + len * sp,
        z[2] + u[1] * dt,
        u[0],
        u[1],
    );
    // Partial derivatives of the position update.
    let dx_dyaw = -len * sp;
    let dy_dyaw = len * cp;
    let dx_dv = dt * s * cp;
    let dy_dv = dt * s * sp;
    let dlen_dw = u[0] * dt * ds * half;
    let dx_dw = dlen_dw * cp - len * sp * half;
    let dy_dw = dlen_dw * sp + len * cp * half;
    let mut am = MatA::<T>::identity();
    am[(0, 2)] = dx_dyaw;
    am[(1, 2)] = dy_dyaw;
    am[(0, 3)] = dx_dv;
    am[(1, 3)] = dy_dv;
    am[(0, 4)] = dx_dw;
    am[(1, 4)] = dy_dw;
    am[(2, 4)] = dt;
    let mut bm = MatB::<T>::zeros();
    bm[(0, 0)] = dx_dv;
    bm[(1, 0)] = dy_dv;
    bm[(0, 1)] = dx_dw;
    bm[(1, 1)] = dy_dw;
    bm[(2, 1)] = dt;
    bm[(3, 0)] = T::one();
    bm[(4, 1)] = T::one();
    (next, am, bm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_matches_fine_euler_integration() {
        let z = StateVec::<f64>::new(0.3, -0.2, 0.7, 0.0, 0.0);
        for &(v, w) in &[
            (1.0, 0.0),
            (0.8, 1.5),
            (-0.5, -1.2),
            (0.0, 1.0),
            (1.2, 30.0),
        ] {
            let u = InputVec::new(v, w);
            let exact = step(&z, &u, 0.05);
            let (mut x, mut y, mut t) = (z[0], z[1], z[2]);
            let n = 100_000;
            let h = 0.05 / n as f64;
            for _ in 0..n {
                // Midpoint rule: second order, so 1e5 steps are far below 1e-9.
                let tm = t + 0.5 * h * w;
                x += h * v * tm.cos();
                y += h * v * tm.sin();
                t += h * w;
            }
            assert!(
                (exact[0] - x).abs() < 1e-9 && (exact[1] - y).abs() < 1e-9,
                "{v} {w}"
            );
            assert!((exact[2] - t).abs() < 1e-9);
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let z = StateVec::<f64>::new(1.0, 2.0, -0.4, 0.6, 0.9);
        let d = InputVec::<f64>::new(0.05, -0.1);
        let (next, am, bm) = step_jacobians(&z, &d, 0.05);
        let h = 1e-6;
        for j in 0..NX {
            let mut zp = z;
            zp[j] += h;
            let mut zm = z;
            zm[j] -= h;
            let fp = step_jacobians(&zp, &d, 0.05).0;
            let fm = step_jacobians(&zm, &d, 0.05).0;
            for i in 0..NX {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                assert!(
                    (fd - am[(i, j)]).abs() < 1e-7,
                    "A[{i},{j}] {fd} vs {}",
                    am[(i, j)]
                );
            }
        }
        for j in 0..NU {
            let mut dp = d;
            dp[j] += h;
            let mut dm = d;
            dm[j] -= h;
            let fp = step_jacobians(&z, &dp, 0.05).0;
            let fm = step_jacobians(&z, &dm, 0.05).0;
            for i in 0..NX {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                assert!((fd - bm[(i, j)]).abs() < 1e-7, "B[{i},{j}]");
            }
        }
        let u = InputVec::new(z[3] + d[0], z[4] + d[1]);
        assert_eq!(step(&z, &u, 0.05), next);
    }
}
