//! # sage_character
//!
//! Drive a game's own humanoid character with sage_avatar's SMPL-22 poses, whatever its rig:
//! [`CharacterSource`] reads what a glTF / VRM file holds (only the skin's joints count as
//! bones), [`bones::detect`] finds the humanoid bones (built-in conventions, VRM `humanBones`, or
//! a map file), and [`CharacterRig`] binds them: the reference pose from the inverse bind
//! matrices, facing, T- or A-pose, proportions as an SMPL-topology [`sage_body::Skeleton`] for
//! the solve stage, and the retarget of every pose onto every joint (see [`rig`]).
//!
//! Bevy-free: the `bevy_sage` plugin uses it to drive characters a game has loaded.

#![warn(missing_docs)]
#![allow(clippy::needless_range_loop)]

pub mod bones;
pub mod rig;
pub mod source;

pub use bones::{BoneError, BoneMapFile, HumanoidMap};
pub use rig::{BindError, CharacterPose, CharacterRig, Facing, PoseTargets, Soles};
pub use source::{CharacterSource, SourceError};
