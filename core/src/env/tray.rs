//! SurRoL's tray (`tray.urdf`, `tray_pad.urdf`): a base plate with four borders, and for
//! NeedlePick a foam pad on it.

use glam::Vec3;
use rapier3d::prelude::{ColliderBuilder, ColliderHandle, PhysicsWorld, SharedShape};

use super::scene::{fixed_box, FRICTION};
use super::SCALING;

/// Tray centre (x, y) and its base height for the padded and plain trays.
const CENTRE: (f32, f32) = (0.55 * SCALING, 0.0);

/// The tray's base height: the URDF origins differ between the two trays (0.6751 vs 0.6781,
/// unscaled).
fn base(pad: bool) -> f32 {
    if pad {
        0.6751 * SCALING
    } else {
        0.6781 * SCALING
    }
}

/// The plate's centre and half-thickness: it sits on the origin, and its top is what the
/// gauze rests on.
fn plate(pad: bool) -> (f32, f32) {
    (base(pad) + 0.0008, 0.000362 * SCALING / 2.0)
}

/// The pad's centre and height.
fn pad(z0: f32) -> (f32, f32) {
    (z0 + 0.0036 * SCALING, 0.0052 * SCALING)
}

/// The height of the surface objects rest on: the pad's top, or the plate's.
pub fn surface_top(with_pad: bool) -> f32 {
    if with_pad {
        let (centre, h) = pad(base(true));
        centre + h / 2.0
    } else {
        let (centre, half) = plate(false);
        centre + half
    }
}

/// Builds the tray and returns its colliders.
pub fn build(world: &mut PhysicsWorld, with_pad: bool) -> Vec<ColliderHandle> {
    let s = SCALING;
    let z0 = base(with_pad);
    let (cx, cy) = CENTRE;
    let (plate_centre, plate_half) = plate(with_pad);
    let mut parts = vec![];
    parts.push(fixed_box(world, Vec3::new(cx, cy, plate_centre), Vec3::new(0.120 * s, 0.196 * s, 2.0 * plate_half)));
    for sy in [-1.0, 1.0] {
        parts.push(fixed_box(
            world,
            Vec3::new(cx, cy + sy * 0.095 * s, z0 + 0.011 * s),
            Vec3::new(0.120 * s, 0.003 * s, 0.022 * s),
        ));
    }
    for sx in [-1.0, 1.0] {
        parts.push(fixed_box(
            world,
            Vec3::new(cx + sx * 0.058 * s, cy, z0 + 0.011 * s),
            Vec3::new(0.003 * s, 0.196 * s, 0.022 * s),
        ));
    }
    if with_pad {
        let (pad_centre, pad_h) = pad(z0);
        parts.push(fixed_box(world, Vec3::new(cx, cy, pad_centre), Vec3::new(0.101 * s, 0.170 * s, pad_h)));
    } else {
        // Without the pad the 1.8 mm (sim) plate itself carries the object, and a finger
        // pressing the gauze down pushed it into the plate, where a box inside a box has no
        // contact, and it fell for ever (a learned policy found this). A half-space at the
        // plate's top keeps every contact below it pointing up: SurRoL's table under the tray
        // is level with the plate to within 1.5 mm. The thin plate stays for the view.
        parts.push(
            world.colliders.insert(
                ColliderBuilder::new(SharedShape::halfspace(Vec3::Z))
                    .translation(Vec3::new(cx, cy, surface_top(false)))
                    .friction(FRICTION),
            ),
        );
    }
    parts
}
