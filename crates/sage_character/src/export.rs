//! Motion onto a character, written as a glTF animation: the character's own file (`.glb` /
//! `.vrm`) comes back with one more animation that any glTF viewer, DCC tool or game engine
//! plays.
//!
//! Every frame of an SMPL-22 [`Clip`] (model frame, Z up) goes through the same retarget the
//! plugin uses on a live avatar ([`CharacterRig::pose`]): the clip's rotations (turned into the
//! Y-up frame glTF uses, `sage_body::frames`) on the character's own proportions
//! ([`CharacterRig::skeleton`], missing SMPL joints shared as in the plugin), the pelvis path
//! scaled by the leg lengths and raised or lowered so the character's feet are as far above
//! the floor as the clip's (a foot down in the clip, at its 5th-percentile height, is a sole on
//! the floor), the soles never below the floor (y = 0). The animation has a rotation channel for
//! every skin joint and a translation channel for every joint whose translation moves (the
//! pelvis, a stretched limb, a detached IK foot); keys at the clip's frame rate, linear
//! interpolation, quaternions sign-continuous from key to key so no player spins the long way
//! round.
//!
//! The file's meshes, skins, materials and earlier animations are kept as they are; the new
//! data is appended to its binary chunk. The written file is parsed and validated again before
//! it is returned, so a file this module hands back is a file a glTF reader accepts.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! # let clip: sage_motion::clip::Clip = unimplemented!();
//! let bytes = std::fs::read("wooden_mannequin.glb")?;
//! let glb = sage_character::export::animation_glb(&bytes, None, &clip, &Default::default())?;
//! std::fs::write("motion.glb", glb.bytes)?;
//! # Ok(()) }
//! ```

use crate::bones::BoneMapFile;
use crate::rig::{BindError, CharacterPose, CharacterRig, PoseTargets};
use crate::source::CharacterSource;
use glam::{Quat, Vec3};
use gltf::json;
use json::validation::{Checked, USize64};
use sage_body::{
    Joint, NUM_JOINTS, Skeleton, forward_kinematics, model_to_bevy_pos, model_to_bevy_rot,
};
use sage_motion::clip::Clip;
use std::borrow::Cow;

/// How the animation is made.
#[derive(Clone, Debug, PartialEq)]
pub struct AnimationOptions {
    /// The animation's name in the file (`None`: the clip's name).
    pub name: Option<String>,
    /// Solve the character's own arms and legs so its wrists and ankles are where the SMPL
    /// skeleton's are (what the plugin does); `false` copies the rotations only.
    pub limbs: bool,
    /// How much a limb may stretch to reach its goal (see [`PoseTargets::max_stretch`]).
    pub max_stretch: f32,
}

impl Default for AnimationOptions {
    fn default() -> Self {
        Self {
            name: None,
            limbs: true,
            max_stretch: 0.25,
        }
    }
}

/// A written animation.
#[derive(Clone, Debug)]
pub struct AnimationGlb {
    /// The `.glb` file.
    pub bytes: Vec<u8>,
    /// The animation's index among the file's animations.
    pub animation: usize,
    /// Keys per channel (the clip's frames).
    pub frames: usize,
    /// Rotation channels.
    pub rotation_channels: usize,
    /// Translation channels.
    pub translation_channels: usize,
    /// Scene units per metre the pelvis path was scaled by ([`motion_scale`]).
    pub scale: f32,
}

/// Why an animation cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The character does not bind.
    #[error(transparent)]
    Bind(#[from] BindError),
    /// The file is not a glTF this module can extend.
    #[error("{0}")]
    File(String),
    /// Nothing to write.
    #[error("the clip has no frames")]
    Empty,
    /// A frame is not finite.
    #[error("frame {0}: the pose is not finite")]
    NotFinite(usize),
    /// The written file did not read back.
    #[error("the written file does not validate: {0}")]
    Invalid(String),
}

/// Scene units per metre of the pelvis path: the character's leg length against the SMPL mean
/// skeleton's (a character with short legs and a big head walks with its own stride, not its
/// height's).
pub fn motion_scale(rig: &CharacterRig) -> f32 {
    rig.skeleton.leg_length() / Skeleton::smpl_mean().leg_length()
}

/// The character's pose for every frame of `clip` (model frame, metres, floor at z = 0), in the
/// character's scene space (Y up).
pub fn character_poses(
    rig: &CharacterRig,
    clip: &Clip,
    opts: &AnimationOptions,
) -> Result<Vec<CharacterPose>, ExportError> {
    let k = motion_scale(rig);
    // the lowest foot joint's height above the soles: the soles stay on or above y = 0
    let floor = rig.soles.toe.min(rig.soles.ankle);
    let smpl = Skeleton::smpl_mean();
    // the clip's lowest foot joint per frame, and its height when a foot is down (5th percentile)
    let lowest = |p: &[Vec3; NUM_JOINTS], height: fn(Vec3) -> f32| {
        FEET.iter()
            .map(|&j| height(p[j]))
            .fold(f32::INFINITY, f32::min)
    };
    let feet: Vec<f32> = clip
        .local_rotations
        .iter()
        .zip(&clip.root_translation)
        .map(|(l, r)| lowest(&forward_kinematics(&smpl, l, *r).positions, |p| p.z))
        .collect();
    let planted = percentile(&feet, 0.05);
    let mut out = Vec::with_capacity(clip.num_frames());
    for (t, (local, root)) in clip
        .local_rotations
        .iter()
        .zip(&clip.root_translation)
        .enumerate()
    {
        let mut local = *local;
        local[0] = model_to_bevy_rot(local[0]);
        rig.share_missing(&mut local);
        // the pelvis path scaled, first at height 0; then the whole pose raised or lowered so
        // the character's lowest leg joint is as far above its floor as the clip's feet are
        let mut pelvis = model_to_bevy_pos(*root) * k;
        pelvis.y = 0.0;
        let fk = forward_kinematics(&rig.skeleton, &local, pelvis);
        let global: [Quat; NUM_JOINTS] = fk.global_rotations;
        let solve = |lift: f32, floor: Option<f32>| {
            let up = Vec3::Y * lift;
            let at = |j: Joint| fk.positions[j.index()] + up;
            let targets = opts.limbs.then(|| PoseTargets {
                floor,
                max_stretch: opts.max_stretch,
                ..PoseTargets::new(
                    [Joint::LeftWrist, Joint::RightWrist].map(at),
                    [Joint::LeftAnkle, Joint::RightAnkle].map(at),
                )
            });
            rig.pose(&global, at(Joint::Pelvis), targets.as_ref())
        };
        let low = rig.lowest_leg_point(&solve(0.0, None));
        let pose = solve(floor + (feet[t] - planted) * k - low, Some(floor));
        if !pose.rotations.iter().all(|q| q.is_finite())
            || !pose.translations.iter().all(|p| p.is_finite())
        {
            return Err(ExportError::NotFinite(t));
        }
        out.push(pose);
    }
    Ok(out)
}

/// `file` (a `.glb` / `.vrm` character) with `clip` added as an animation on its skin's joints.
/// `map` as for [`CharacterRig::bind`].
pub fn animation_glb(
    file: &[u8],
    map: Option<&BoneMapFile>,
    clip: &Clip,
    opts: &AnimationOptions,
) -> Result<AnimationGlb, ExportError> {
    if clip.num_frames() == 0 {
        return Err(ExportError::Empty);
    }
    let src = CharacterSource::from_slice(file, "character", None).map_err(BindError::from)?;
    let rig = CharacterRig::bind(src, map)?;
    let poses = character_poses(&rig, clip, opts)?;
    let gltf = gltf::Gltf::from_slice(file).map_err(|e| ExportError::File(e.to_string()))?;
    let mut blob = gltf.blob.clone().unwrap_or_default();
    let mut root = gltf.document.into_json();
    match root.buffers.first() {
        Some(b) if b.uri.is_some() => {
            return Err(ExportError::File(
                "the file's first buffer is external (a .gltf): convert it to .glb first".into(),
            ));
        }
        Some(_) => {}
        None => {
            root.buffers.push(json::Buffer {
                byte_length: USize64(0),
                name: None,
                uri: None,
                extensions: None,
                extras: Default::default(),
            });
        }
    }
    blob.truncate(root.buffers[0].byte_length.0 as usize);
    let joints = &rig.source.joints;
    let n = poses.len();
    let mut w = Writer {
        root: &mut root,
        blob: &mut blob,
    };

    let times: Vec<f32> = (0..n).map(|i| i as f32 / clip.fps).collect();
    let input = w.accessor(
        &times,
        1,
        json::accessor::Type::Scalar,
        Some((vec![times[0]], vec![times[n - 1]])),
    );
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    let mut sampler = |w: &mut Writer, data: Vec<f32>, comps: usize, ty, node: usize, path| {
        let output = w.accessor(&data, comps, ty, None);
        samplers.push(json::animation::Sampler {
            input,
            interpolation: Checked::Valid(json::animation::Interpolation::Linear),
            output,
            extensions: None,
            extras: Default::default(),
        });
        channels.push(json::animation::Channel {
            sampler: json::Index::new(samplers.len() as u32 - 1),
            target: json::animation::Target {
                node: json::Index::new(node as u32),
                path: Checked::Valid(path),
                extensions: None,
                extras: Default::default(),
            },
            extensions: None,
            extras: Default::default(),
        });
    };
    let (mut rot_ch, mut tr_ch) = (0, 0);
    for (k, jt) in joints.iter().enumerate() {
        let mut data = Vec::with_capacity(4 * n);
        let mut prev = Quat::IDENTITY;
        for (i, p) in poses.iter().enumerate() {
            let mut q = p.rotations[k].normalize();
            if i > 0 && q.dot(prev) < 0.0 {
                q = -q;
            }
            prev = q;
            data.extend_from_slice(&q.to_array());
        }
        sampler(
            &mut w,
            data,
            4,
            json::accessor::Type::Vec4,
            jt.node,
            json::animation::Property::Rotation,
        );
        rot_ch += 1;
        let moves = poses
            .iter()
            .any(|p| p.translations[k].distance(jt.translation) > 1e-6 * rig.head_height);
        if moves {
            let data: Vec<f32> = poses
                .iter()
                .flat_map(|p| p.translations[k].to_array())
                .collect();
            sampler(
                &mut w,
                data,
                3,
                json::accessor::Type::Vec3,
                jt.node,
                json::animation::Property::Translation,
            );
            tr_ch += 1;
        }
    }
    root.buffers[0].byte_length = USize64(blob.len() as u64);
    let name = opts.name.clone().unwrap_or_else(|| clip.name.clone());
    root.animations.push(json::Animation {
        channels,
        name: Some(name),
        samplers,
        extensions: None,
        extras: Default::default(),
    });
    let animation = root.animations.len() - 1;
    let text = root
        .to_vec()
        .map_err(|e| ExportError::Invalid(e.to_string()))?;
    let bytes = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0, // to_vec computes it
        },
        json: Cow::Owned(text),
        bin: Some(Cow::Owned(blob)),
    }
    .to_vec()
    .map_err(|e| ExportError::Invalid(e.to_string()))?;
    gltf::Gltf::from_slice(&bytes).map_err(|e| ExportError::Invalid(e.to_string()))?;
    Ok(AnimationGlb {
        bytes,
        animation,
        frames: n,
        rotation_channels: rot_ch,
        translation_channels: tr_ch,
        scale: motion_scale(&rig),
    })
}

/// The SMPL foot joints (ankles and toes).
const FEET: [usize; 4] = [7, 8, 10, 11];

/// The `q`-quantile of `v` (nearest rank; `v` non-empty). NaN sorts last.
fn percentile(v: &[f32], q: f32) -> f32 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f32 * q).round() as usize]
}

/// Appends accessors to buffer 0.
struct Writer<'a> {
    root: &'a mut json::Root,
    blob: &'a mut Vec<u8>,
}

impl Writer<'_> {
    fn accessor(
        &mut self,
        data: &[f32],
        comps: usize,
        ty: json::accessor::Type,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> json::Index<json::Accessor> {
        while !self.blob.len().is_multiple_of(4) {
            self.blob.push(0);
        }
        let offset = self.blob.len();
        for v in data {
            self.blob.extend_from_slice(&v.to_le_bytes());
        }
        let view = self.root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64((data.len() * 4) as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: None,
            extensions: None,
            extras: Default::default(),
        });
        let value = |v: Vec<f32>| Some(serde_json::json!(v));
        let (min, max) = bounds.map_or((None, None), |(a, b)| (value(a), value(b)));
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64((data.len() / comps) as u64),
            component_type: Checked::Valid(json::accessor::GenericComponentType(
                json::accessor::ComponentType::F32,
            )),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(ty),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Affine3A;

    fn asset(p: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../assets")
            .join(p)
    }

    /// A walk-like clip (model frame, Z up): the pelvis moving forward `lift` above a T-pose's
    /// standing height, hips and knees swinging, arms waving. Made Y up, then turned.
    fn clip_at(frames: usize, lift: f32) -> Clip {
        use sage_body::{bevy_to_model_pos, bevy_to_model_rot};
        let smpl = Skeleton::smpl_mean();
        let pelvis_h = -smpl.rest_positions()[10].y.min(smpl.rest_positions()[11].y) + lift;
        let mut local_rotations = Vec::new();
        let mut root_translation = Vec::new();
        for i in 0..frames {
            let t = i as f32 / 60.0;
            let s = (t * 6.0).sin();
            let mut q = [Quat::IDENTITY; NUM_JOINTS];
            q[0] = Quat::from_rotation_y(0.3 * t);
            q[1] = Quat::from_rotation_x(-0.5 * s);
            q[2] = Quat::from_rotation_x(0.5 * s);
            q[4] = Quat::from_rotation_x(0.4 * (1.0 + s));
            q[5] = Quat::from_rotation_x(0.4 * (1.0 - s));
            q[16] = Quat::from_rotation_z(-1.0 + 0.3 * s);
            q[17] = Quat::from_rotation_z(1.0 + 0.3 * s);
            q[18] = Quat::from_rotation_y(0.6 * s);
            q[15] = Quat::from_rotation_x(0.2 * s);
            q[0] = bevy_to_model_rot(q[0]);
            local_rotations.push(q);
            root_translation.push(bevy_to_model_pos(Vec3::new(0.1 * t, pelvis_h, 0.8 * t)));
        }
        Clip {
            name: "walk".into(),
            subject: String::new(),
            source: "test".into(),
            dataset: String::new(),
            fps: 60.0,
            local_rotations,
            root_translation,
        }
    }

    fn clip(frames: usize) -> Clip {
        clip_at(frames, 0.1) // clear of the floor: the pelvis is not lifted
    }

    /// Sampled node-local (rotation, translation) of every joint at key `i`, from the written
    /// animation as a glTF reader sees it.
    fn read_back(bytes: &[u8], anim: usize, rig: &CharacterRig) -> Vec<Vec<(Quat, Vec3)>> {
        let g = gltf::Gltf::from_slice(bytes).unwrap();
        let blob = g.blob.clone().unwrap();
        let a = g.document.animations().nth(anim).unwrap();
        let joints = &rig.source.joints;
        let mut keys: Vec<Vec<(Quat, Vec3)>> = Vec::new();
        for ch in a.channels() {
            let r = ch.reader(|_| Some(&blob));
            let times: Vec<f32> = r.read_inputs().unwrap().collect();
            if keys.is_empty() {
                keys =
                    vec![joints.iter().map(|j| (j.rotation, j.translation)).collect(); times.len()];
            }
            for (i, t) in times.iter().enumerate() {
                assert!((t - i as f32 / 60.0).abs() < 1e-6, "key {i} at {t}");
            }
            let k = rig
                .source
                .joint_of_node(ch.target().node().index())
                .expect("a channel on a skin joint");
            match r.read_outputs().unwrap() {
                gltf::animation::util::ReadOutputs::Rotations(q) => {
                    for (i, q) in q.into_f32().enumerate() {
                        keys[i][k].0 = Quat::from_array(q);
                    }
                }
                gltf::animation::util::ReadOutputs::Translations(p) => {
                    for (i, p) in p.enumerate() {
                        keys[i][k].1 = Vec3::from_array(p);
                    }
                }
                _ => panic!("only rotations and translations are written"),
            }
        }
        keys
    }

    /// Scene-space joint positions from node-local transforms (the file's hierarchy).
    fn scene_positions(rig: &CharacterRig, local: &[(Quat, Vec3)]) -> Vec<Vec3> {
        let mut g: Vec<Affine3A> = Vec::new();
        for (k, j) in rig.source.joints.iter().enumerate() {
            let parent = j.parent.map_or(j.pre, |p| g[p] * j.pre);
            let (q, t) = local[k];
            g.push(parent * Affine3A::from_scale_rotation_translation(j.scale, q, t));
        }
        g.iter().map(|a| a.translation.into()).collect()
    }

    /// A walk on the mannequin and on the robot (an armature scaled ×100 and turned, IK feet
    /// outside the leg chain, a big head on short legs): each file reads back with the
    /// animation, the keys are the retarget's poses, and played through the file's own
    /// hierarchy the joints are the clip's pose on the character's proportions (wrists, ankles,
    /// pelvis, head), upright on every frame, the feet down at the floor.
    #[test]
    fn a_walk_plays_back_as_retargeted() {
        for (name, path) in [
            ("mannequin", "mannequin/wooden_mannequin.glb"),
            ("robot", "characters/robot-expressive/RobotExpressive.glb"),
        ] {
            check_walk(name, &std::fs::read(asset(path)).unwrap());
        }
    }

    fn check_walk(name: &str, file: &[u8]) {
        let c = clip(90);
        let out = animation_glb(file, None, &c, &AnimationOptions::default()).unwrap();
        let rig = CharacterRig::bind(
            CharacterSource::from_slice(&out.bytes, "out", None).unwrap(),
            None,
        )
        .unwrap();
        // the original's meshes and skin are still there, and the new animation is last
        let (a, b) = (
            gltf::Gltf::from_slice(file).unwrap(),
            gltf::Gltf::from_slice(&out.bytes).unwrap(),
        );
        assert_eq!(a.document.meshes().count(), b.document.meshes().count());
        assert_eq!(a.document.skins().count(), b.document.skins().count());
        assert_eq!(
            b.document.animations().count(),
            a.document.animations().count() + 1
        );
        assert_eq!(out.animation, a.document.animations().count());
        let anim = b.document.animations().nth(out.animation).unwrap();
        assert_eq!(anim.name(), Some("walk"));
        assert_eq!(out.frames, 90);
        assert_eq!(out.rotation_channels, rig.source.joints.len());
        assert!(out.translation_channels >= 1, "the pelvis moves");
        let want = character_poses(&rig, &c, &AnimationOptions::default()).unwrap();
        let keys = read_back(&out.bytes, out.animation, &rig);
        assert_eq!(keys.len(), 90);
        let (w, k) = (rig.body_to_scene, out.scale);
        let (mut rot, mut limb, mut pelvis, mut head) = (0f32, 0f32, 0f32, 0f32);
        let mut low = f32::INFINITY;
        let bone = |j: Joint| rig.map.bones[j.index()].unwrap();
        for (i, key) in keys.iter().enumerate() {
            for (kk, (q, _)) in key.iter().enumerate() {
                rot = rot.max(sage_body::rotation::angle_between(
                    *q,
                    want[i].rotations[kk],
                ));
            }
            let pos = scene_positions(&rig, key);
            // the clip on the character's proportions, Y up, from the pelvis the file has
            let mut local = c.local_rotations[i];
            local[0] = model_to_bevy_rot(local[0]);
            rig.share_missing(&mut local);
            let root = w.inverse() * pos[bone(Joint::Pelvis)];
            let path = model_to_bevy_pos(c.root_translation[i]) * k;
            pelvis = pelvis.max(Vec3::new(root.x - path.x, 0.0, root.z - path.z).length());
            let fk = forward_kinematics(&rig.skeleton, &local, root);
            let fk_at = |j: usize| w * fk.positions[j];
            // upright: the head well above the pelvis (scene up is the body frame's Y)
            let up = w * Vec3::Y;
            let rise = (pos[bone(Joint::Head)] - pos[bone(Joint::Pelvis)]).dot(up);
            assert!(
                rise > 0.25 * rig.head_height,
                "{name} frame {i}: head {rise} above the pelvis"
            );
            for j in [
                Joint::LeftWrist,
                Joint::RightWrist,
                Joint::LeftAnkle,
                Joint::RightAnkle,
            ] {
                limb = limb.max(pos[bone(j)].distance(fk_at(j.index())));
            }
            head = head.max(pos[bone(Joint::Head)].distance(fk_at(15)));
            low = low.min(rig.lowest_leg_point(&want[i]));
        }
        let h = rig.head_height;
        println!(
            "{name}: scale {k:.3}, rotations {rot:.1e} rad, wrists/ankles {:.1e}, pelvis path {:.1e}, \
             head {:.1e} (of the height); lowest leg joint {:.3} of the height, soles at {:.3}",
            limb / h,
            pelvis / h,
            head / h,
            low / h,
            rig.soles.toe.min(rig.soles.ankle) / h
        );
        let floor = rig.soles.toe.min(rig.soles.ankle);
        assert!(low >= floor - 1e-4 * h, "{name}: a sole below the floor");
        assert!(rot < 1e-5, "{name}: {rot}");
        // within a millimetre or two: where a sole meets the floor the limbs are solved again
        assert!(limb < 1e-3 * h, "{name}: {limb}");
        assert!(pelvis < 1e-5 * h, "{name}: {pelvis}");
        assert!(head < 1e-4 * h, "{name}: {head}");
        // a walk: some frame has a foot down at the floor (the soles), not hovering
        assert!(
            low < floor + 0.03 * h,
            "{name}: lowest {low}, floor {floor}"
        );
    }

    /// Keys are sign-continuous, a file that is not glTF is refused, an empty clip is refused,
    /// and a NaN frame is reported with its index.
    #[test]
    fn bad_input_is_refused_with_the_reason() {
        let file = std::fs::read(asset("mannequin/wooden_mannequin.glb")).unwrap();
        let opts = AnimationOptions::default();
        let e = animation_glb(b"not a gltf", None, &clip(3), &opts).unwrap_err();
        assert!(matches!(e, ExportError::Bind(_)), "{e}");
        let e = animation_glb(&file, None, &clip(0), &opts).unwrap_err();
        assert!(matches!(e, ExportError::Empty), "{e}");
        let mut c = clip(5);
        c.root_translation[3].x = f32::NAN;
        let e = animation_glb(&file, None, &c, &opts).unwrap_err();
        assert!(matches!(e, ExportError::NotFinite(3)), "{e}");
        // a clip sunk into the floor is lifted: the soles stay on or above y = 0
        let rig = CharacterRig::bind(CharacterSource::from_slice(&file, "m", None).unwrap(), None)
            .unwrap();
        let sunk = clip_at(30, -0.2);
        let floor = rig.soles.toe.min(rig.soles.ankle);
        for p in character_poses(&rig, &sunk, &opts).unwrap() {
            let low = rig.lowest_leg_point(&p);
            assert!(low >= floor - 1e-4, "{low} below {floor}");
        }
        // a clip whose root turns by more than half a turn still has no sign flip between keys
        let mut c = clip(60);
        for (i, q) in c.local_rotations.iter_mut().enumerate() {
            q[0] = Quat::from_rotation_y(i as f32 * 0.2);
        }
        let out = animation_glb(&file, None, &c, &opts).unwrap();
        let g = gltf::Gltf::from_slice(&out.bytes).unwrap();
        let blob = g.blob.clone().unwrap();
        let a = g.document.animations().nth(out.animation).unwrap();
        for ch in a.channels() {
            if let gltf::animation::util::ReadOutputs::Rotations(q) =
                ch.reader(|_| Some(&blob)).read_outputs().unwrap()
            {
                let q: Vec<Quat> = q.into_f32().map(Quat::from_array).collect();
                for p in q.windows(2) {
                    assert!(p[0].dot(p[1]) >= 0.0, "sign flip between keys");
                }
            }
        }
    }
}
