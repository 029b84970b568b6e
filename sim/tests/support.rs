//! Supports of the environment (`[[support]]` in an object description): fixed parts in the
//! palm frame that the object rests or pushes against, reported as unsensed contacts.

use dexlink_common::{FingerMap, HandModel, Vec3};
use dexlink_sim::{ContactBody, FingerCommand, ObjectSpec, SimConfig, SimHand};

/// Release the screwdriver with the fingers held straight (clear of it) and let it go for
/// 1 s. Returns how far its centre fell, mm, and the support's force on it at the end, N.
fn drop_on(table: Option<&str>) -> (f64, Vec3) {
    let hand = HandModel::default_hand();
    let mut text = dexlink_sim::object::BUILTIN[0].1.to_string();
    if let Some(t) = table {
        text.push_str(t);
    }
    let spec = ObjectSpec::from_toml(&text).unwrap();
    let mut sim = SimHand::new(&hand, Some(&spec), SimConfig::default()).unwrap();
    let z0 = sim.reading().object_position_mm.z;
    sim.release_object();
    let cmd = FingerMap::splat(3, FingerCommand::hold([0.0; 3]));
    for _ in 0..250 {
        sim.step(&cmd).unwrap();
    }
    let fell = z0 - sim.reading().object_position_mm.z;
    let support: Vec3 = sim
        .unsensed_contacts()
        .iter()
        .filter(|c| c.body == ContactBody::Support)
        .map(|c| c.force_n)
        .sum();
    (fell, support)
}

#[test]
fn a_table_support_holds_the_released_object_up_with_its_weight() {
    // a table whose top is 0.5 mm under the grip (radius 15 at z = -55)
    let table = r#"
[[support]]
shape = "box"
size_mm = [40.0, 200.0, 10.0]
position_mm = [10.0, 0.0, -75.5]
"#;
    let (fell, force) = drop_on(Some(table));
    let weight = 0.06 * 9.81;
    println!("on the table: fell {fell:.3} mm, support force {force:?} N (weight {weight:.3} N)");
    assert!(
        fell > 0.0 && fell < 1.5,
        "fell {fell} mm onto a table 0.5 mm below"
    );
    assert!(
        (force.z - weight).abs() < 0.05 * weight,
        "the table carries the weight: {force:?}"
    );
    assert!(force.x.abs() < 0.05 && force.y.abs() < 0.05, "{force:?}");
    // without it, the same object falls freely (g t²/2 = 4.9 m in 1 s)
    let (fell, force) = drop_on(None);
    assert!(fell > 1000.0, "no table: fell only {fell} mm");
    assert_eq!(force, Vec3::zeros());
}
