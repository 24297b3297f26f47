//! The wooden mannequin (`crates/bevy_sage/mannequin/wooden_mannequin.glb`, Apache-2.0; embedded
//! with the `mannequin` feature, see [`MANNEQUIN_PATH`]): its 54-joint rig
//! and, with the `mannequin` feature, its skinned mesh bound to an avatar's joint entities.
//!
//! Joints 0–21 are the SMPL body joints (PHC names), 22–53 hands and fingers, which stay fixed
//! children of the wrists. Both the mannequin and SMPL rest in a T-pose with identity local
//! rotations in the SMPL body frame (Y up, facing +Z), so estimated local rotations apply as they
//! are; the mannequin keeps its own bone lengths. The table is the glTF's node translations
//! (checked against the file by a test).

use bevy::math::Vec3;
use sage_body::{NUM_JOINTS, Skeleton};

/// The mannequin's asset path: compiled into the crate with the `mannequin` feature and served
/// from Bevy's `embedded://` source, so a game needs no copy in its own `assets/` folder.
pub const MANNEQUIN_PATH: &str = "embedded://bevy_sage/mannequin/wooden_mannequin.glb";

/// The mannequin file's bytes (`crates/bevy_sage/mannequin/wooden_mannequin.glb`).
#[cfg(feature = "mannequin")]
pub const MANNEQUIN_GLB: &[u8] = include_bytes!("../mannequin/wooden_mannequin.glb");

/// Joints of the mannequin's skin, in skin order: `(node name, parent, rest translation)`.
/// Joint 0's translation is the pelvis's rest position above the floor (the feet touch y = 0).
#[allow(clippy::excessive_precision)] // the file's f32 values, printed to round-trip
pub const MANNEQUIN_JOINTS: [(&str, Option<usize>, [f32; 3]); 54] = [
    ("Pelvis", None, [-0.00179505802, 0.970174313, 0.0282191392]),
    (
        "L_Hip",
        Some(0),
        [0.082371898, -0.0899381638, -0.00310212001],
    ),
    (
        "R_Hip",
        Some(0),
        [-0.0787817165, -0.0899380445, -0.00310212001],
    ),
    (
        "Torso",
        Some(0),
        [0.00179505802, 0.0941858292, 0.00350715034],
    ),
    (
        "L_Knee",
        Some(1),
        [0.0192595422, -0.377316773, -0.010453566],
    ),
    (
        "R_Knee",
        Some(2),
        [-0.0172758922, -0.377412856, -0.0104535669],
    ),
    ("Spine", Some(3), [0.0, 0.122622252, -0.00254121795]),
    (
        "L_Ankle",
        Some(4),
        [0.00123764575, -0.398137629, -0.0521222614],
    ),
    (
        "R_Ankle",
        Some(5),
        [0.000855267048, -0.398138702, -0.0521222651],
    ),
    ("Chest", Some(6), [0.0, 0.0802598, -0.0241731536]),
    ("L_Toe", Some(7), [0.0125583261, -0.0716395378, 0.142706394]),
    ("R_Toe", Some(8), [-0.0121820942, -0.0717046261, 0.14270626]),
    ("Neck", Some(9), [0.0, 0.195830107, -0.019965807]),
    (
        "L_Thorax",
        Some(9),
        [0.0546924956, 0.118832827, -0.0252448097],
    ),
    (
        "R_Thorax",
        Some(9),
        [-0.0546924956, 0.118832827, -0.0252448097],
    ),
    ("Head", Some(12), [0.0, 0.0956441164, -0.00150041468]),
    (
        "L_Shoulder",
        Some(13),
        [0.11066027, 0.0123808384, 0.00337310322],
    ),
    (
        "R_Shoulder",
        Some(14),
        [-0.110660285, 0.0123808384, 0.00337310322],
    ),
    (
        "L_Elbow",
        Some(16),
        [0.268090904, 0.0119314194, -0.0127023496],
    ),
    (
        "R_Elbow",
        Some(17),
        [-0.268090904, 0.0119314194, -0.0127023496],
    ),
    (
        "L_Wrist",
        Some(18),
        [0.269042969, 0.00403368473, -0.0131689459],
    ),
    (
        "R_Wrist",
        Some(19),
        [-0.269042939, 0.00403368473, -0.0131689459],
    ),
    ("L_Hand", Some(20), [0.0, 0.0, 0.0]),
    ("R_Hand", Some(21), [0.0, 0.0, 0.0]),
    (
        "L_Index1",
        Some(22),
        [0.090595901, -0.0045427084, 0.0238280054],
    ),
    (
        "L_Index2",
        Some(24),
        [0.0369468331, -0.00171864033, 0.00160377473],
    ),
    (
        "L_Index3",
        Some(25),
        [0.0231323242, -0.00117087364, 0.00148902275],
    ),
    (
        "L_Middle1",
        Some(22),
        [0.0895653367, 0.00276124477, -0.0011816062],
    ),
    (
        "L_Middle2",
        Some(27),
        [0.0459347367, -0.00285446644, -0.00502007827],
    ),
    (
        "L_Middle3",
        Some(28),
        [0.0282236934, -0.00198960304, -0.00292753801],
    ),
    (
        "L_Pinky1",
        Some(22),
        [0.0781760216, -0.0127933025, -0.0419135839],
    ),
    (
        "L_Pinky2",
        Some(30),
        [0.0240251422, -0.00155889988, -0.0153855756],
    ),
    (
        "L_Pinky3",
        Some(31),
        [0.017393887, -0.00083386898, -0.0108047202],
    ),
    (
        "L_Ring1",
        Some(22),
        [0.0978121161, -0.00874936581, -0.0243096501],
    ),
    (
        "L_Ring2",
        Some(33),
        [0.0278339982, 0.00164413452, -0.00437296927],
    ),
    (
        "L_Ring3",
        Some(34),
        [0.0226621628, -0.00138795376, -0.00647666305],
    ),
    (
        "L_Thumb1",
        Some(22),
        [0.018774271, -0.0142396688, 0.0241084807],
    ),
    (
        "L_Thumb2",
        Some(36),
        [0.0286092162, -0.000418663025, 0.0247536283],
    ),
    (
        "L_Thumb3",
        Some(37),
        [0.0277785659, -0.00122153759, 0.0188316312],
    ),
    (
        "R_Index1",
        Some(23),
        [-0.0905960202, -0.0045427084, 0.0238280054],
    ),
    (
        "R_Index2",
        Some(39),
        [-0.0369467139, -0.00171864033, 0.00160377473],
    ),
    (
        "R_Index3",
        Some(40),
        [-0.0222956538, -0.00177872181, 0.00148902275],
    ),
    (
        "R_Middle1",
        Some(23),
        [-0.0895653367, 0.00276124477, -0.0011816062],
    ),
    (
        "R_Middle2",
        Some(42),
        [-0.0459347367, -0.00285446644, -0.00502007827],
    ),
    (
        "R_Middle3",
        Some(43),
        [-0.0282236934, -0.00198960304, -0.00292753801],
    ),
    (
        "R_Pinky1",
        Some(23),
        [-0.0781760216, -0.0127933025, -0.0419135839],
    ),
    (
        "R_Pinky2",
        Some(45),
        [-0.0240252018, -0.00155889988, -0.0153855756],
    ),
    (
        "R_Pinky3",
        Some(46),
        [-0.017393887, -0.00083386898, -0.0108047202],
    ),
    (
        "R_Ring1",
        Some(23),
        [-0.087215662, -0.00076508522, -0.0251338929],
    ),
    (
        "R_Ring2",
        Some(48),
        [-0.0387257338, -0.00434732437, -0.00967729837],
    ),
    (
        "R_Ring3",
        Some(49),
        [-0.0272186399, -0.0030298233, -0.00705072284],
    ),
    (
        "R_Thumb1",
        Some(23),
        [-0.0187743306, -0.0142396688, 0.0241084807],
    ),
    (
        "R_Thumb2",
        Some(51),
        [-0.0286091566, -0.000418663025, 0.0247536283],
    ),
    (
        "R_Thumb3",
        Some(52),
        [-0.0277785659, -0.00122153759, 0.0188316312],
    ),
];

/// Height of the mannequin's toe joints (10, 11) above its soles at rest, metres.
pub const TOE_CLEARANCE: f32 = TOE_HEIGHT;
/// Height of the mannequin's ankle joints (7, 8) above its soles at rest, metres.
pub const ANKLE_CLEARANCE: f32 = ANKLE_HEIGHT;

const fn rest_height(mut j: usize) -> f32 {
    let mut y = 0.0;
    loop {
        y += MANNEQUIN_JOINTS[j].2[1];
        match MANNEQUIN_JOINTS[j].1 {
            Some(p) => j = p,
            None => return y,
        }
    }
}
const TOE_HEIGHT: f32 = (rest_height(10) + rest_height(11)) * 0.5;
const ANKLE_HEIGHT: f32 = (rest_height(7) + rest_height(8)) * 0.5;

/// The mannequin's 22 body joints as a [`Skeleton`] (its own rest offsets).
pub fn mannequin_skeleton() -> Skeleton {
    let mut o = [Vec3::ZERO; NUM_JOINTS];
    for (j, off) in o.iter_mut().enumerate().skip(1) {
        *off = Vec3::from_array(MANNEQUIN_JOINTS[j].2);
    }
    Skeleton::from_offsets(o)
}
