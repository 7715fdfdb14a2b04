//! SurRoL's tray (`tray.urdf`, `tray_pad.urdf`): a base plate with four borders, and for
//! NeedlePick a foam pad on it.

use glam::Vec3;
use rapier3d::prelude::{ColliderBuilder, PhysicsWorld, SharedShape};

use super::scene::{fixed_box, FRICTION};
use super::SCALING;

/// Tray centre (x, y) and its base height for the padded and plain trays.
const CENTRE: (f32, f32) = (0.55 * SCALING, 0.0);

/// Builds the tray and returns the height of the surface objects rest on.
pub fn build(world: &mut PhysicsWorld, pad: bool) -> f32 {
    let s = SCALING;
    // The URDF origins differ between the two trays (0.6751 vs 0.6781, unscaled).
    let z0 = if pad { 0.6751 * s } else { 0.6781 * s };
    let (cx, cy) = CENTRE;
    let plate_half = 0.000362 * s / 2.0;
    // The plate sits on the origin; its top is what the gauze rests on.
    let plate_centre = z0 + 0.0008;
    fixed_box(world, Vec3::new(cx, cy, plate_centre), Vec3::new(0.120 * s, 0.196 * s, 2.0 * plate_half));
    for sy in [-1.0, 1.0] {
        fixed_box(
            world,
            Vec3::new(cx, cy + sy * 0.095 * s, z0 + 0.011 * s),
            Vec3::new(0.120 * s, 0.003 * s, 0.022 * s),
        );
    }
    for sx in [-1.0, 1.0] {
        fixed_box(
            world,
            Vec3::new(cx + sx * 0.058 * s, cy, z0 + 0.011 * s),
            Vec3::new(0.003 * s, 0.196 * s, 0.022 * s),
        );
    }
    if pad {
        let pad_centre = z0 + 0.0036 * s;
        let pad_h = 0.0052 * s;
        fixed_box(world, Vec3::new(cx, cy, pad_centre), Vec3::new(0.101 * s, 0.170 * s, pad_h));
        pad_centre + pad_h / 2.0
    } else {
        // Without the pad the 1.8 mm (sim) plate itself carries the object, and a finger
        // pressing the gauze down pushed it into the plate, where a box inside a box has no
        // contact, and it fell for ever (a learned policy found this). A half-space at the
        // plate's top keeps every contact below it pointing up: SurRoL's table under the tray
        // is level with the plate to within 1.5 mm. The thin plate stays for the view.
        let top = plate_centre + plate_half;
        world.colliders.insert(
            ColliderBuilder::new(SharedShape::halfspace(Vec3::Z))
                .translation(Vec3::new(cx, cy, top))
                .friction(FRICTION),
        );
        top
    }
}
