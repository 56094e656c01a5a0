//! Contact mechanics of a parallel gripper's flat fingers: whether a finger's push can be
//! held by the friction at the places its face touches. Used by the hand search
//! ([`crate::candidates`], on the map's points and normals) and by the simulator's grasp judge
//! (`operator::truth`, on the true surfaces), so that both read a contact the same way.

use nalgebra::Vector3;

/// Whether the unit direction `d` lies in the convex cone spanned by the friction cones of
/// half-angle `half_angle` (rad) about the unit `normals`: the contacts can then push back
/// along `d` with every contact force inside its own cone (no slip). Each cone is inner-
/// approximated by 32 rays on its boundary; in the central projection about `d` the test is
/// whether the origin lies in the convex hull of the rays' images (no angular gap of half a
/// turn or more around it).
pub fn in_friction_hull(d: &Vector3<f64>, normals: &[Vector3<f64>], half_angle: f64) -> bool {
    if normals.iter().any(|n| n.dot(d) >= half_angle.cos()) {
        return true;
    }
    let perp = |v: &Vector3<f64>| {
        let other = if v.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = v.cross(&other).normalize();
        (e1, v.cross(&e1))
    };
    let (e1, e2) = perp(d);
    let mut angles = Vec::new();
    for n in normals {
        let (f1, f2) = perp(n);
        for j in 0..32 {
            let phi = std::f64::consts::TAU * j as f64 / 32.0;
            let ray = n * half_angle.cos() + (f1 * phi.cos() + f2 * phi.sin()) * half_angle.sin();
            let w = ray.dot(d);
            if w > 1e-9 {
                angles.push((ray.dot(&e2) / w).atan2(ray.dot(&e1) / w));
            }
        }
    }
    if angles.is_empty() {
        return false;
    }
    angles.sort_by(f64::total_cmp);
    let wrap = angles[0] + std::f64::consts::TAU - angles[angles.len() - 1];
    let widest = angles.windows(2).map(|w| w[1] - w[0]).fold(wrap, f64::max);
    widest < std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Unit, UnitQuaternion};

    #[test]
    fn the_friction_hull_holds_a_push_between_cones_not_beside_them() {
        let d = Vector3::z();
        let tilt = |deg: f64, axis: Vector3<f64>| {
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), deg.to_radians()) * d
        };
        let cone = 20f64.to_radians();
        assert!(in_friction_hull(&d, &[tilt(15.0, Vector3::x())], cone));
        assert!(!in_friction_hull(&d, &[tilt(25.0, Vector3::x())], cone));
        // Two contacts on either side, each out of its cone: together they hold.
        let pair = [tilt(35.0, Vector3::x()), tilt(-35.0, Vector3::x())];
        assert!(in_friction_hull(&d, &pair, cone));
        // Both on the same side: no.
        let same = [tilt(25.0, Vector3::x()), tilt(40.0, Vector3::x())];
        assert!(!in_friction_hull(&d, &same, cone));
        // Three around the push, 30 deg out: held.
        let ring = [
            tilt(30.0, Vector3::x()),
            tilt(30.0, Vector3::y()),
            tilt(-30.0, Vector3::x()),
        ];
        assert!(in_friction_hull(&d, &ring, cone));
        // The pair at +-35 deg about x holds pushes tilted out of its plane (about y) only as
        // far as its cones reach: about 24 deg.
        assert!(in_friction_hull(&tilt(20.0, Vector3::y()), &pair, cone));
        assert!(!in_friction_hull(&tilt(30.0, Vector3::y()), &pair, cone));
    }
}
