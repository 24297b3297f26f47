//! What a character file contains that the retarget needs: the skin's joints (names, hierarchy,
//! node rest transforms), their bind pose from the inverse bind matrices, the skinned vertices in
//! the bind pose (for where the soles are), and a VRM `humanBones` table if the file has one.
//!
//! Only the joints of a skin count as bones: meshes and helper nodes may share joint names.

use glam::{Affine3A, Mat4, Quat, Vec3};
use std::path::Path;

/// One joint of a character's skin.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceJoint {
    /// Node name (empty if the node has none).
    pub name: String,
    /// glTF node index.
    pub node: usize,
    /// Index (into [`CharacterSource::joints`]) of the nearest ancestor that is a skin joint.
    pub parent: Option<usize>,
    /// Transform from the parent joint's node frame (or the scene, for a top joint) to this
    /// node's parent frame: the rest transforms of any non-joint nodes in between (an armature
    /// node with its scale and axis change sits here).
    pub pre: Affine3A,
    /// Node-local rest translation.
    pub translation: Vec3,
    /// Node-local rest rotation.
    pub rotation: Quat,
    /// Node-local rest scale.
    pub scale: Vec3,
    /// The joint's global transform (scene space) in the bind pose: the inverse of its inverse
    /// bind matrix, or the node rest pose when the skin has none.
    pub bind: Affine3A,
}

impl SourceJoint {
    /// The node-local rest transform.
    pub fn rest_local(&self) -> Affine3A {
        Affine3A::from_scale_rotation_translation(self.scale, self.rotation, self.translation)
    }
}

/// A skinned vertex in the bind pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BindVertex {
    /// Position in scene space, bind pose.
    pub position: Vec3,
    /// The joint (index into [`CharacterSource::joints`]) with the largest weight.
    pub joint: usize,
    /// Sum of the vertex's four weights as stored (1 when normalised).
    pub weight_sum: f32,
}

/// A VRM humanoid bone: its VRM name (`"leftUpperArm"`) and the glTF node.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VrmBone {
    /// VRM bone name.
    pub bone: String,
    /// glTF node index.
    pub node: usize,
}

/// A character as read from a glTF 2.0 / VRM file.
#[derive(Clone, Debug, PartialEq)]
pub struct CharacterSource {
    /// Where it came from (for messages).
    pub origin: String,
    /// The skin's joints, parents before children.
    pub joints: Vec<SourceJoint>,
    /// Skinned vertices in the bind pose.
    pub vertices: Vec<BindVertex>,
    /// The VRM 0.x (`extensions.VRM.humanoid.humanBones`) or 1.0
    /// (`extensions.VRMC_vrm.humanoid.humanBones`) table, if present.
    pub vrm: Option<Vec<VrmBone>>,
    /// `0` for VRM 0.x, `1` for VRM 1.0, `None` without VRM.
    pub vrm_version: Option<u8>,
}

/// Why a character file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The file cannot be read.
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    /// Not a glTF the reader understands.
    #[error("{0}: not a readable glTF 2.0 / VRM file: {1}")]
    Gltf(String, String),
    /// A buffer the file refers to is missing.
    #[error("{0}: buffer {1} is not available ({2})")]
    Buffer(String, usize, String),
    /// The file has no skin.
    #[error("{0}: no skin (a character needs a skinned mesh and its joints)")]
    NoSkin(String),
    /// Something in the skin is not usable.
    #[error("{0}: {1}")]
    Skin(String, String),
}

impl CharacterSource {
    /// Reads a `.glb`, `.vrm` or `.gltf` file (external buffers next to it).
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, SourceError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| SourceError::Io(shown.clone(), e))?;
        Self::from_slice(&bytes, &shown, path.parent())
    }

    /// Reads a glTF from memory; `base` resolves external buffer URIs (`None`: only embedded
    /// and `data:` buffers).
    pub fn from_slice(
        bytes: &[u8],
        origin: &str,
        base: Option<&Path>,
    ) -> Result<Self, SourceError> {
        // (the gltf crate's validation indexes some arrays unchecked: gltf-json 1.4.1 panics on
        // a primitive whose POSITION accessor does not exist; found by tests/fuzz.rs)
        let parsed = std::panic::catch_unwind(|| gltf::Gltf::from_slice(bytes)).map_err(|_| {
            SourceError::Gltf(
                origin.to_string(),
                "the glTF validation failed on it (an index that points at nothing)".into(),
            )
        })?;
        let g = parsed.map_err(|e| SourceError::Gltf(origin.to_string(), e.to_string()))?;
        let mut buffers: Vec<Vec<u8>> = Vec::new();
        for b in g.document.buffers() {
            let data = match b.source() {
                gltf::buffer::Source::Bin => g.blob.clone().ok_or_else(|| {
                    SourceError::Buffer(origin.into(), b.index(), "no binary chunk".into())
                })?,
                gltf::buffer::Source::Uri(uri) => read_uri(uri, base)
                    .map_err(|e| SourceError::Buffer(origin.into(), b.index(), e))?,
            };
            if data.len() < b.length() {
                return Err(SourceError::Buffer(
                    origin.into(),
                    b.index(),
                    format!("{} bytes, the file says {}", data.len(), b.length()),
                ));
            }
            buffers.push(data);
        }
        let doc = &g.document;
        if doc.skins().count() == 0 {
            return Err(SourceError::NoSkin(origin.to_string()));
        }
        let get = |b: gltf::Buffer<'_>| buffers.get(b.index()).map(Vec::as_slice);
        // node parents
        let n = doc.nodes().count();
        let mut node_parent = vec![None; n];
        for node in doc.nodes() {
            for c in node.children() {
                node_parent[c.index()] = Some(node.index());
            }
        }
        // a node that is its own ancestor (a malformed file; glTF requires a tree)
        for start in 0..n {
            let (mut i, mut steps) = (start, 0);
            while let Some(p) = node_parent[i] {
                i = p;
                steps += 1;
                if steps > n {
                    return Err(SourceError::Gltf(
                        origin.to_string(),
                        format!("node {start}'s parents form a loop (the nodes must form a tree)"),
                    ));
                }
            }
        }
        let local = |i: usize| -> Affine3A {
            let node = doc.nodes().nth(i).expect("node index in range");
            let (t, r, s) = node.transform().decomposed();
            Affine3A::from_scale_rotation_translation(
                Vec3::from_array(s),
                Quat::from_array(r).normalize(),
                Vec3::from_array(t),
            )
        };
        let mut global_cache: Vec<Option<Affine3A>> = vec![None; n];
        fn global(
            i: usize,
            parent: &[Option<usize>],
            local: &dyn Fn(usize) -> Affine3A,
            cache: &mut Vec<Option<Affine3A>>,
        ) -> Affine3A {
            if let Some(g) = cache[i] {
                return g;
            }
            let g = match parent[i] {
                Some(p) => global(p, parent, local, cache) * local(i),
                None => local(i),
            };
            cache[i] = Some(g);
            g
        }

        // every skin's joints (exporters such as FBX2glTF make one skin per mesh part), each
        // joint with the first inverse bind matrix found for it
        let mut skin_nodes: Vec<usize> = Vec::new();
        let mut ibm_of: Vec<Option<Mat4>> = Vec::new();
        for skin in doc.skins() {
            let nodes: Vec<usize> = skin.joints().map(|j| j.index()).collect();
            let ibms: Option<Vec<Mat4>> = skin
                .reader(get)
                .read_inverse_bind_matrices()
                .map(|it| it.map(|m| Mat4::from_cols_array_2d(&m)).collect());
            if let Some(m) = &ibms
                && m.len() != nodes.len()
            {
                return Err(SourceError::Skin(
                    origin.into(),
                    format!(
                        "skin {}: {} inverse bind matrices for {} joints",
                        skin.index(),
                        m.len(),
                        nodes.len()
                    ),
                ));
            }
            for (k, &node) in nodes.iter().enumerate() {
                if !skin_nodes.contains(&node) {
                    skin_nodes.push(node);
                    ibm_of.push(ibms.as_ref().map(|m| m[k]));
                }
            }
        }
        // order joints parents first (skins may list them in any order)
        let depth = |mut i: usize| {
            let mut d = 0;
            while let Some(p) = node_parent[i] {
                d += 1;
                i = p;
            }
            d
        };
        let mut order: Vec<usize> = (0..skin_nodes.len()).collect();
        order.sort_by_key(|&k| (depth(skin_nodes[k]), k));
        let mut joints: Vec<SourceJoint> = Vec::with_capacity(order.len());
        let mut skin_to_joint = vec![0usize; skin_nodes.len()];
        for &k in &order {
            let node_i = skin_nodes[k];
            let node = doc.nodes().nth(node_i).expect("joint node");
            // nearest skin-joint ancestor, and the non-joint nodes in between
            let mut pre = Affine3A::IDENTITY;
            let mut p = node_parent[node_i];
            let mut parent = None;
            while let Some(pi) = p {
                if let Some(jk) = joints.iter().position(|j| j.node == pi) {
                    parent = Some(jk);
                    break;
                }
                pre = local(pi) * pre;
                p = node_parent[pi];
            }
            let (t, r, s) = node.transform().decomposed();
            let bind = match ibm_of[k] {
                Some(m) => {
                    if !m.is_finite() || m.determinant().abs() < 1e-12 {
                        return Err(SourceError::Skin(
                            origin.into(),
                            format!(
                                "joint `{}`: its inverse bind matrix is not invertible",
                                node.name().unwrap_or("")
                            ),
                        ));
                    }
                    // the bind space to the scene: fixed below from the top joint
                    Affine3A::from_mat4(m.inverse())
                }
                None => global(node_i, &node_parent, &local, &mut global_cache),
            };
            skin_to_joint[k] = joints.len();
            joints.push(SourceJoint {
                name: node.name().unwrap_or("").to_string(),
                node: node_i,
                parent,
                pre,
                translation: Vec3::from_array(t),
                rotation: Quat::from_array(r).normalize(),
                scale: Vec3::from_array(s),
                bind,
            });
        }

        // The inverse bind matrices map from the space the vertices are in; exporters often
        // leave an armature node's scale and axis change out of them. That space is placed in
        // the scene by the top joint, whose rest pose is its bind pose.
        let top = &joints[0];
        let to_scene = top.pre * top.rest_local() * top.bind.inverse();
        if !to_scene.is_finite() {
            return Err(SourceError::Skin(
                origin.into(),
                "the top joint's bind pose is degenerate".into(),
            ));
        }
        for j in &mut joints {
            j.bind = to_scene * j.bind;
        }
        // skinned vertices of every skinned mesh, in the bind pose (scene space)
        let mut vertices = Vec::new();
        for node in doc.nodes() {
            let (Some(mesh), Some(skin)) = (node.mesh(), node.skin()) else {
                continue;
            };
            let local_joints: Vec<usize> = skin
                .joints()
                .map(|j| {
                    skin_to_joint[skin_nodes
                        .iter()
                        .position(|&n| n == j.index())
                        .expect("union of skins")]
                })
                .collect();
            for prim in mesh.primitives() {
                let r = prim.reader(get);
                let (Some(pos), Some(js), Some(ws)) =
                    (r.read_positions(), r.read_joints(0), r.read_weights(0))
                else {
                    continue;
                };
                for ((p, j), w) in pos.zip(js.into_u16()).zip(ws.into_f32()) {
                    let (mut best, mut bw, mut sum) = (0usize, -1f32, 0f32);
                    for c in 0..4 {
                        sum += w[c];
                        if w[c] > bw {
                            bw = w[c];
                            best = j[c] as usize;
                        }
                    }
                    let Some(&joint) = local_joints.get(best) else {
                        return Err(SourceError::Skin(
                            origin.into(),
                            format!(
                                "a vertex of mesh `{}` refers to joint {best}, its skin has {}",
                                mesh.name().unwrap_or(""),
                                local_joints.len()
                            ),
                        ));
                    };
                    vertices.push(BindVertex {
                        position: to_scene.transform_point3(Vec3::from_array(p)),
                        joint,
                        weight_sum: sum,
                    });
                }
            }
        }

        // rigid meshes hung under a joint (FBX exports often have feet or heads as separate
        // unskinned parts): placed by that joint's bind pose
        for node in doc.nodes() {
            let Some(mesh) = node.mesh() else { continue };
            if node.skin().is_some() {
                continue;
            }
            let mut chain = local(node.index());
            let mut p = node_parent[node.index()];
            let mut owner = None;
            while let Some(pi) = p {
                if let Some(jk) = joints.iter().position(|j| j.node == pi) {
                    owner = Some(jk);
                    break;
                }
                chain = local(pi) * chain;
                p = node_parent[pi];
            }
            let Some(jk) = owner else { continue };
            let m = joints[jk].bind * chain;
            for prim in mesh.primitives() {
                if let Some(pos) = prim.reader(get).read_positions() {
                    for p in pos {
                        vertices.push(BindVertex {
                            position: m.transform_point3(Vec3::from_array(p)),
                            joint: jk,
                            weight_sum: 1.0,
                        });
                    }
                }
            }
        }
        let (vrm, vrm_version) = read_vrm(doc, origin)?;
        Ok(Self {
            origin: origin.to_string(),
            joints,
            vertices,
            vrm,
            vrm_version,
        })
    }

    /// Index of the joint with this node name.
    pub fn joint_named(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Index of the joint on glTF node `node`.
    pub fn joint_of_node(&self, node: usize) -> Option<usize> {
        self.joints.iter().position(|j| j.node == node)
    }

    /// The largest sum of skin weights over the vertices (1 for normalised weights).
    pub fn max_weight_sum(&self) -> f32 {
        self.vertices
            .iter()
            .map(|v| v.weight_sum)
            .fold(0.0, f32::max)
    }

    /// Whether joint `j` descends from joint `a` (or is `a`).
    pub fn descends_from(&self, mut j: usize, a: usize) -> bool {
        loop {
            if j == a {
                return true;
            }
            match self.joints[j].parent {
                Some(p) => j = p,
                None => return false,
            }
        }
    }
}

fn read_uri(uri: &str, base: Option<&Path>) -> Result<Vec<u8>, String> {
    use base64::Engine;
    if let Some(rest) = uri.strip_prefix("data:") {
        let (_, data) = rest
            .split_once(";base64,")
            .ok_or("a data: URI that is not base64")?;
        return base64::engine::general_purpose::STANDARD
            .decode(data)
            .map_err(|e| e.to_string());
    }
    let base = base.ok_or("an external buffer and no folder to look in")?;
    let decoded = percent_decode(uri);
    let p = base.join(&decoded);
    std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let hex = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2]))
        {
            out.push(h * 16 + l);
            i += 3;
            continue;
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

type VrmTable = (Option<Vec<VrmBone>>, Option<u8>);

fn read_vrm(doc: &gltf::Document, origin: &str) -> Result<VrmTable, SourceError> {
    let bad = |what: &str| SourceError::Skin(origin.into(), format!("VRM humanoid: {what}"));
    if let Some(v0) = doc.extension_value("VRM") {
        let list = v0
            .pointer("/humanoid/humanBones")
            .and_then(|v| v.as_array())
            .ok_or_else(|| bad("extensions.VRM has no humanoid.humanBones list"))?;
        let mut out = Vec::new();
        for b in list {
            let (Some(bone), Some(node)) = (
                b.get("bone").and_then(|v| v.as_str()),
                b.get("node").and_then(|v| v.as_u64()),
            ) else {
                return Err(bad("an entry without `bone` and `node`"));
            };
            out.push(VrmBone {
                bone: bone.to_string(),
                node: node as usize,
            });
        }
        return Ok((Some(out), Some(0)));
    }
    if let Some(v1) = doc.extension_value("VRMC_vrm") {
        let map = v1
            .pointer("/humanoid/humanBones")
            .and_then(|v| v.as_object())
            .ok_or_else(|| bad("extensions.VRMC_vrm has no humanoid.humanBones object"))?;
        let mut out = Vec::new();
        for (bone, v) in map {
            let node = v
                .get("node")
                .and_then(|v| v.as_u64())
                .ok_or_else(|| bad("a bone without `node`"))?;
            out.push(VrmBone {
                bone: bone.clone(),
                node: node as usize,
            });
        }
        return Ok((Some(out), Some(1)));
    }
    Ok((None, None))
}
