//! Synthetic characters, written as real glTF 2.0 / VRM files: a skin whose joints a test (or a
//! game's own test) names and places, a box of skinned vertices along every bone, and optionally
//! a VRM `humanBones` table and an embedded texture. The readers, the bone detection and the
//! plugin load them like any file an artist exports.
//!
//! [`SyntheticRig::humanoid`] lays out SMPL's mean body (1.7 m, soles at height 0) with the bones
//! a test asks for, in a T- or A-pose, Y- or Z-up:
//!
//! ```
//! use sage_character::synthetic::{Layout, SyntheticRig};
//! use sage_character::CharacterRig;
//! let rig = SyntheticRig::humanoid(&Layout::default(), |bone| Some(bone.unity_name()));
//! let glb = rig.to_glb();
//! let src = sage_character::CharacterSource::from_slice(&glb, "synthetic", None)?;
//! let bound = CharacterRig::bind(src, None)?;
//! assert_eq!(bound.map.convention, "humanoid");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use glam::{Mat4, Quat, Vec3};
use sage_body::{NUM_JOINTS, Skeleton};
use serde_json::{Value, json};

/// One joint of a synthetic skin.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticJoint {
    /// Node name.
    pub name: String,
    /// Parent joint (index into [`SyntheticRig::joints`]; parents come first).
    pub parent: Option<usize>,
    /// Position in the bind pose (scene space).
    pub position: Vec3,
    /// Where the bone's box of vertices ends (`None`: no vertices skinned to it).
    pub tip: Option<Vec3>,
    /// The SMPL joint a correct detection maps it to (what the test checks).
    pub smpl: Option<usize>,
}

/// A synthetic skinned character.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SyntheticRig {
    /// The skin's joints, parents first.
    pub joints: Vec<SyntheticJoint>,
    /// VRM 0.x `humanBones` (VRM bone name → joint index), written when not empty.
    pub vrm0: Vec<(String, usize)>,
    /// An image embedded in the file's binary chunk and used by its material:
    /// (MIME type, bytes), e.g. `("image/jpeg", …)`.
    pub image: Option<(String, Vec<u8>)>,
}

/// A bone of [`SyntheticRig::humanoid`]'s body.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bone {
    /// A root at the floor, parent of the pelvis.
    Root,
    /// An SMPL joint (0–21).
    Smpl(usize),
    /// The end of the head (no vertices).
    HeadEnd,
    /// Left (`true`) or right index finger, joint 1 or 2.
    Index(bool, u8),
    /// Left or right toe end (no vertices).
    ToeEnd(bool),
    /// A twist bone half way along the left or right upper arm.
    UpperArmTwist(bool),
}

impl Bone {
    /// Unity humanoid style names (`Hips`, `UpperArm_L`, `Index1_L`; the SMPL joints as
    /// `sage_motion::export::BVH_JOINT_NAMES`).
    pub fn unity_name(self) -> String {
        let side = |l: bool| if l { "L" } else { "R" };
        match self {
            Bone::Root => "Root".into(),
            Bone::Smpl(j) => sage_motion::export::BVH_JOINT_NAMES[j].into(),
            Bone::HeadEnd => "Head_End".into(),
            Bone::Index(l, k) => format!("Index{k}_{}", side(l)),
            Bone::ToeEnd(l) => format!("Toes_End_{}", side(l)),
            Bone::UpperArmTwist(l) => format!("UpperArm_Twist_{}", side(l)),
        }
    }
}

/// How [`SyntheticRig::humanoid`] lays out its body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layout {
    /// How far the upper arms hang below horizontal, degrees (0: T-pose; 30, 45: A-poses).
    pub arm_angle: f32,
    /// Z up (Blender's frame, facing −Y) instead of Y up (glTF's, facing +Z).
    pub z_up: bool,
    /// Scale of the whole body (1: SMPL's mean, 1.7 m).
    pub scale: f32,
    /// Add the finger, end and twist bones.
    pub extras: bool,
}

impl Default for Layout {
    fn default() -> Self {
        Self {
            arm_angle: 0.0,
            z_up: false,
            scale: 1.0,
            extras: true,
        }
    }
}

impl SyntheticRig {
    /// SMPL's mean body (soles at 0, Y up, facing +Z, arms `layout.arm_angle` below
    /// horizontal), every bone `name` gives a name to (`None`: the bone is left out; its
    /// children hang from its parent).
    pub fn humanoid(layout: &Layout, mut name: impl FnMut(Bone) -> Option<String>) -> Self {
        let smpl = Skeleton::smpl_mean();
        let mut p = smpl.rest_positions();
        let floor = p[10].y.min(p[7].y) - 0.02;
        for q in &mut p {
            q.y -= floor;
        }
        // arms down about the forward axis at each shoulder, the upper arm `arm_angle` below
        // horizontal (SMPL's mean rest pose has them 3–4° down)
        for (l, chain) in [(true, [16usize, 18, 20]), (false, [17, 19, 21])] {
            let d = (p[chain[1]] - p[chain[0]]).normalize();
            let now = (-d.y).asin();
            let a = (layout.arm_angle.to_radians() - now) * if l { -1.0 } else { 1.0 };
            let r = Quat::from_rotation_z(a);
            let s = p[chain[0]];
            for j in &chain[1..] {
                p[*j] = s + r * (p[*j] - s);
            }
        }
        let hand = |l: bool| {
            let (e, w) = if l { (18, 20) } else { (19, 21) };
            (p[w] - p[e]).normalize()
        };
        let mut bones: Vec<(Bone, Option<Bone>, Vec3, Option<Vec3>)> = Vec::new();
        let tip_of = |j: usize| -> Vec3 {
            match j {
                15 => p[15] + Vec3::Y * 0.18,
                10 | 11 => p[j] + Vec3::Z * 0.06,
                20 | 21 => p[j] + hand(j == 20) * 0.18,
                _ => {
                    let kids: Vec<usize> = (0..NUM_JOINTS)
                        .filter(|&c| sage_body::skeleton::PARENTS[c] == Some(j))
                        .collect();
                    kids.iter().map(|&c| p[c]).sum::<Vec3>() / kids.len().max(1) as f32
                }
            }
        };
        let root = Bone::Root;
        bones.push((root, None, Vec3::ZERO, None));
        for j in 0..NUM_JOINTS {
            let parent = sage_body::skeleton::PARENTS[j].map_or(root, Bone::Smpl);
            bones.push((Bone::Smpl(j), Some(parent), p[j], Some(tip_of(j))));
        }
        if layout.extras {
            bones.push((Bone::HeadEnd, Some(Bone::Smpl(15)), tip_of(15), None));
            for l in [true, false] {
                let w = if l { 20 } else { 21 };
                let h = hand(l);
                bones.push((
                    Bone::Index(l, 1),
                    Some(Bone::Smpl(w)),
                    p[w] + h * 0.1,
                    Some(p[w] + h * 0.14),
                ));
                bones.push((
                    Bone::Index(l, 2),
                    Some(Bone::Index(l, 1)),
                    p[w] + h * 0.14,
                    Some(p[w] + h * 0.18),
                ));
                let t = if l { 10 } else { 11 };
                bones.push((Bone::ToeEnd(l), Some(Bone::Smpl(t)), tip_of(t), None));
                let (s, e) = if l { (16, 18) } else { (17, 19) };
                bones.push((
                    Bone::UpperArmTwist(l),
                    Some(Bone::Smpl(s)),
                    0.5 * (p[s] + p[e]),
                    Some(p[e]),
                ));
            }
            // the elbow hangs from the twist bone
            for (b, parent, ..) in &mut bones {
                if let Bone::Smpl(j @ (18 | 19)) = *b {
                    *parent = Some(Bone::UpperArmTwist(j == 18));
                }
            }
            // the upper arm's box ends at the twist bone
            for (b, _, _, tip) in &mut bones {
                if let Bone::Smpl(j @ (16 | 17)) = *b {
                    *tip = Some(0.5 * (p[j] + p[j + 2]));
                }
            }
            // reorder: parents first
            let mut ordered = Vec::new();
            let mut left = bones.clone();
            while !left.is_empty() {
                let (ready, rest): (Vec<_>, Vec<_>) = left.into_iter().partition(|b| {
                    b.1.is_none_or(|pb| ordered.iter().any(|o: &(Bone, _, _, _)| o.0 == pb))
                });
                assert!(!ready.is_empty(), "a loop in the synthetic body");
                ordered.extend(ready);
                left = rest;
            }
            bones = ordered;
        }
        let turn = if layout.z_up {
            Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)
        } else {
            Quat::IDENTITY
        };
        let place = |v: Vec3| turn * (v * layout.scale);
        // names; a left-out bone's children hang from its nearest kept ancestor
        let named: Vec<Option<String>> = bones.iter().map(|b| name(b.0)).collect();
        let mut index_of = vec![None; bones.len()];
        let mut joints = Vec::new();
        for (i, (b, parent, pos, tip)) in bones.iter().enumerate() {
            let Some(nm) = &named[i] else { continue };
            let mut pb = *parent;
            let mut parent_idx = None;
            while let Some(x) = pb {
                let k = bones.iter().position(|c| c.0 == x).unwrap();
                if let Some(idx) = index_of[k] {
                    parent_idx = Some(idx);
                    break;
                }
                pb = bones[k].1;
            }
            index_of[i] = Some(joints.len());
            joints.push(SyntheticJoint {
                name: nm.clone(),
                parent: parent_idx,
                position: place(*pos),
                tip: tip.map(place),
                smpl: match b {
                    Bone::Smpl(j) => Some(*j),
                    _ => None,
                },
            });
        }
        Self {
            joints,
            vrm0: Vec::new(),
            image: None,
        }
    }

    /// The file as a binary glTF (`.glb`; with [`SyntheticRig::vrm0`] a VRM 0.x file).
    pub fn to_glb(&self) -> Vec<u8> {
        let (doc, bin) = self.document();
        gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: 0, // to_vec computes it
            },
            json: std::borrow::Cow::Owned(serde_json::to_vec(&doc).expect("JSON")),
            bin: Some(std::borrow::Cow::Owned(bin)),
        }
        .to_vec()
        .expect("a GLB")
    }

    /// The file as a `.gltf` (JSON, the buffer embedded as a base64 `data:` URI).
    pub fn to_gltf(&self) -> Vec<u8> {
        use base64::Engine;
        let (mut doc, bin) = self.document();
        let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
        doc["buffers"][0]["uri"] = json!(format!("data:application/octet-stream;base64,{b64}"));
        serde_json::to_vec_pretty(&doc).expect("JSON")
    }

    fn document(&self) -> (Value, Vec<u8>) {
        let n = self.joints.len();
        let mut bin: Vec<u8> = Vec::new();
        let mut views = Vec::new();
        let mut accessors = Vec::new();
        let mut push = |bytes: &[u8], accessor: Value, target: Option<u32>| {
            while !bin.len().is_multiple_of(4) {
                bin.push(0);
            }
            let mut view = json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()});
            if let Some(t) = target {
                view["target"] = json!(t);
            }
            bin.extend_from_slice(bytes);
            views.push(view);
            let mut a = accessor;
            a["bufferView"] = json!(views.len() - 1);
            accessors.push(a);
            accessors.len() - 1
        };
        // a box of 8 vertices along every bone with a tip, skinned to it
        let (mut pos, mut jts, mut wts, mut idx) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (k, j) in self.joints.iter().enumerate() {
            let Some(tip) = j.tip else { continue };
            let d = tip - j.position;
            let len = d.length().max(1e-4);
            let a = d / len;
            let side = if a.dot(Vec3::Y).abs() < 0.9 {
                Vec3::Y
            } else {
                Vec3::X
            };
            let u = a.cross(side).normalize() * (0.12 * len).clamp(0.01, 0.04);
            let v = a.cross(u).normalize() * (0.12 * len).clamp(0.01, 0.04);
            let base = pos.len() as u32;
            for end in [j.position, tip] {
                for (su, sv) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
                    pos.push(end + u * su + v * sv);
                    jts.push([k as u16, 0, 0, 0]);
                    wts.push([1.0f32, 0.0, 0.0, 0.0]);
                }
            }
            for f in [
                [0, 1, 5],
                [0, 5, 4],
                [1, 2, 6],
                [1, 6, 5],
                [2, 3, 7],
                [2, 7, 6],
                [3, 0, 4],
                [3, 4, 7],
            ] {
                idx.extend(f.iter().map(|x| base + x));
            }
        }
        let mut prims = Vec::new();
        if !pos.is_empty() {
            let (lo, hi) = pos
                .iter()
                .fold((Vec3::MAX, Vec3::MIN), |(a, b), p| (a.min(*p), b.max(*p)));
            let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
            let flat_pos: Vec<f32> = pos.iter().flat_map(|p| p.to_array()).collect();
            let pa = push(
                &f32s(&flat_pos),
                json!({"componentType": 5126, "count": pos.len(), "type": "VEC3", "min": lo.to_array(), "max": hi.to_array()}),
                Some(34962),
            );
            let uv: Vec<f32> = (0..pos.len())
                .flat_map(|i| [(i % 2) as f32, ((i / 2) % 2) as f32])
                .collect();
            let ta = push(
                &f32s(&uv),
                json!({"componentType": 5126, "count": pos.len(), "type": "VEC2"}),
                Some(34962),
            );
            let jb: Vec<u8> = jts.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
            let ja = push(
                &jb,
                json!({"componentType": 5123, "count": pos.len(), "type": "VEC4"}),
                Some(34962),
            );
            let wb: Vec<f32> = wts.iter().flatten().copied().collect();
            let wa = push(
                &f32s(&wb),
                json!({"componentType": 5126, "count": pos.len(), "type": "VEC4"}),
                Some(34962),
            );
            let ib: Vec<u8> = idx.iter().flat_map(|x| x.to_le_bytes()).collect();
            let ia = push(
                &ib,
                json!({"componentType": 5125, "count": idx.len(), "type": "SCALAR"}),
                Some(34963),
            );
            let mut prim = json!({
                "attributes": {"POSITION": pa, "TEXCOORD_0": ta, "JOINTS_0": ja, "WEIGHTS_0": wa},
                "indices": ia,
            });
            if self.image.is_some() {
                prim["material"] = json!(0);
            }
            prims.push(prim);
        }
        // inverse bind matrices: the bind pose is the node rest pose (no rotations)
        let ibm: Vec<f32> = self
            .joints
            .iter()
            .flat_map(|j| Mat4::from_translation(-j.position).to_cols_array())
            .collect();
        let ibm_bytes: Vec<u8> = ibm.iter().flat_map(|x| x.to_le_bytes()).collect();
        let ibm_a = push(
            &ibm_bytes,
            json!({"componentType": 5126, "count": n, "type": "MAT4"}),
            None,
        );
        let mut images = Vec::new();
        if let Some((mime, bytes)) = &self.image {
            while !bin.len().is_multiple_of(4) {
                bin.push(0);
            }
            views.push(json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()}));
            bin.extend_from_slice(bytes);
            images.push(json!({"bufferView": views.len() - 1, "mimeType": mime}));
        }
        let mut nodes: Vec<Value> = self
            .joints
            .iter()
            .enumerate()
            .map(|(k, j)| {
                let from = j.parent.map_or(Vec3::ZERO, |p| self.joints[p].position);
                let kids: Vec<usize> = (0..n)
                    .filter(|&c| self.joints[c].parent == Some(k))
                    .collect();
                let mut node =
                    json!({"name": j.name, "translation": (j.position - from).to_array()});
                if !kids.is_empty() {
                    node["children"] = json!(kids);
                }
                node
            })
            .collect();
        let mesh_node = nodes.len();
        nodes.push(json!({"name": "Body", "mesh": 0, "skin": 0}));
        let tops: Vec<usize> = (0..n)
            .filter(|&k| self.joints[k].parent.is_none())
            .collect();
        let mut scene_nodes = tops.clone();
        scene_nodes.push(mesh_node);
        let mut doc = json!({
            "asset": {"version": "2.0", "generator": "sage_character::synthetic"},
            "scene": 0,
            "scenes": [{"nodes": scene_nodes}],
            "nodes": nodes,
            "meshes": [{"primitives": prims}],
            "skins": [{"joints": (0..n).collect::<Vec<_>>(), "inverseBindMatrices": ibm_a, "skeleton": tops[0]}],
            "accessors": accessors,
            "bufferViews": views,
            "buffers": [{"byteLength": bin.len()}],
        });
        if !images.is_empty() {
            doc["images"] = json!(images);
            doc["textures"] = json!([{"source": 0}]);
            doc["materials"] =
                json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
        }
        if !self.vrm0.is_empty() {
            let human: Vec<Value> = self
                .vrm0
                .iter()
                .map(|(b, k)| json!({"bone": b, "node": k}))
                .collect();
            doc["extensionsUsed"] = json!(["VRM"]);
            doc["extensions"] =
                json!({"VRM": {"specVersion": "0.0", "humanoid": {"humanBones": human}}});
        }
        (doc, bin)
    }
}
