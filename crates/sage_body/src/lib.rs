//! # sage_body
//!
//! The body model every other `sage_avatar` crate stands on:
//!
//! * [`skeleton`]: the 22 SMPL body joints (names, parents, mean rest offsets), the upper/lower
//!   partition SAGE trains on and the joint sets of the paper's metrics;
//! * [`rotation`]: conversions between 6D (`[c0 | c1]`, Gram–Schmidt), matrices, quaternions and
//!   axis-angle, for single values (glam) and for flat `f32` batches;
//! * [`fk`]: forward kinematics from local rotations and a root translation to global rotations
//!   and joint positions, for a frame or a clip, with the rest offsets as a parameter;
//! * [`frames`]: the one conversion between the Bevy frame (Y up) and the model frame (Z up, as
//!   AMASS). Every I/O boundary calls it; nothing re-derives it;
//! * [`packed`]: [`PackedPose`], a pose in 144 bytes for replicating bodies over the network;
//! * [`ik`], [`contact`], [`ground`], [`filter`]: the primitives of the solve stage (analytic
//!   two-bone IK, foot contact and locking, the ground under the feet, the One-Euro filter),
//!   pure functions on world-space chains, used by `sage_solve`.
//!
//! Conventions (see the repository's `README.md`): metres, right-handed frames, the rest pose is a
//! T-pose with identity local rotations, offsets are in SMPL's own Y-up body frame
//! (+X = body's left, +Z = facing direction).
//!
//! ```
//! use sage_body::{Joint, NUM_JOINTS, Skeleton, forward_kinematics, glam::{Quat, Vec3}};
//! // the SMPL mean skeleton at rest, its pelvis 0.95 m above the floor: the head is above it
//! let rig = Skeleton::smpl_mean();
//! let rest = [Quat::IDENTITY; NUM_JOINTS];
//! let fk = forward_kinematics(&rig, &rest, Vec3::new(0.0, 0.95, 0.0));
//! let head = fk.positions[Joint::Head.index()];
//! assert!(head.y > 1.4 && head.y < 1.6, "{head}");
//! // bending the left elbow 90° moves the left wrist and nothing on the right
//! let mut bent = rest;
//! bent[Joint::LeftElbow.index()] = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
//! let fk2 = forward_kinematics(&rig, &bent, Vec3::new(0.0, 0.95, 0.0));
//! assert!(fk2.positions[Joint::LeftWrist.index()].distance(fk.positions[Joint::LeftWrist.index()]) > 0.1);
//! assert_eq!(fk2.positions[Joint::RightWrist.index()], fk.positions[Joint::RightWrist.index()]);
//! ```

#![warn(missing_docs)]
// Joint-indexed math (parents, offsets, per-joint arrays) reads better with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod contact;
pub mod filter;
pub mod fk;
pub mod frames;
pub mod ground;
pub mod ik;
pub mod packed;
pub mod rotation;
pub mod skeleton;

pub use fk::{FkFrame, forward_kinematics, forward_kinematics_clip, global_to_local};
pub use frames::{
    BEVY_TO_MODEL, bevy_to_model_pos, bevy_to_model_rot, model_to_bevy_pos, model_to_bevy_rot,
};
pub use packed::PackedPose;
pub use skeleton::{Joint, NUM_JOINTS, Skeleton};

pub use glam;
