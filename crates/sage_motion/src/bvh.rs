//! A careful BVH parser.
//!
//! Handles any hierarchy, any channel order and rotation order, 3 or 6 (or any mix of position and
//! rotation) channels per joint, CRLF or LF line ends, tabs, `End Site` leaves, and zero-frame
//! (hierarchy-only) files. Malformed files give a [`BvhError`] naming the file and the line; the
//! parser never panics on input.
//!
//! Conventions: rotation channels are Euler angles in degrees, composed in the order listed
//! (`Zrotation Xrotation Yrotation` means `R = Rz · Rx · Ry`); a joint with position channels uses
//! them as its parent-relative translation in place of its `OFFSET` (the usual reading for roots,
//! whose `OFFSET` is normally zero, and for exporters that key every joint's position).
//!
//! Why not a crate: the BVH crates on crates.io (`bvh_anim` 0.4, last released 2020) do not report
//! line numbers and panic on some malformed input; the format is small enough to parse carefully.

use glam::{EulerRot, Quat, Vec3};
use std::path::Path;

/// A parse error with its location.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct BvhError {
    /// The file (or the name given to [`Bvh::parse`]).
    pub file: String,
    /// 1-based line number (0 when the error is not tied to a line, e.g. an I/O error).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// One BVH channel.
#[allow(missing_docs)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    /// Whether this is a rotation channel.
    pub fn is_rotation(self) -> bool {
        matches!(
            self,
            Channel::Xrotation | Channel::Yrotation | Channel::Zrotation
        )
    }
}

/// One joint of the hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    /// Joint name as written.
    pub name: String,
    /// Index of the parent joint (`None` for the root).
    pub parent: Option<usize>,
    /// Parent-relative rest offset, in the file's units.
    pub offset: Vec3,
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within a frame's values.
    pub first_channel: usize,
    /// Offset of the `End Site` below this joint, if any.
    pub end_site: Option<Vec3>,
    /// Line where the joint is declared.
    pub line: usize,
}

/// A parsed BVH file.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// Joints in file (depth-first) order; parents precede children.
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame as declared in the header.
    pub frame_time: f64,
    /// Number of frames.
    pub num_frames: usize,
    /// Channels per frame.
    pub num_channels: usize,
    /// `num_frames × num_channels` values, frame-major.
    pub motion: Vec<f32>,
}

struct Lines<'a> {
    file: &'a str,
    lines: Vec<(usize, Vec<&'a str>)>,
    pos: usize,
}

impl<'a> Lines<'a> {
    fn new(text: &'a str, file: &'a str) -> Self {
        let lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.split_whitespace().collect::<Vec<_>>()))
            .filter(|(_, t)| !t.is_empty())
            .collect();
        Self {
            file,
            lines,
            pos: 0,
        }
    }
    fn err(&self, line: usize, msg: impl Into<String>) -> BvhError {
        BvhError {
            file: self.file.to_string(),
            line,
            message: msg.into(),
        }
    }
    fn last_line(&self) -> usize {
        self.lines.last().map(|l| l.0).unwrap_or(0)
    }
    fn next(&mut self, what: &str) -> Result<(usize, Vec<&'a str>), BvhError> {
        match self.lines.get(self.pos) {
            Some(l) => {
                self.pos += 1;
                Ok(l.clone())
            }
            None => Err(self.err(
                self.last_line(),
                format!("unexpected end of file, expected {what}"),
            )),
        }
    }
    fn peek(&self) -> Option<&(usize, Vec<&'a str>)> {
        self.lines.get(self.pos)
    }
}

fn parse_f32(l: &Lines, line: usize, s: &str, what: &str) -> Result<f32, BvhError> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(l.err(line, format!("{what} is not finite: `{s}`"))),
        Err(_) => Err(l.err(line, format!("{what} is not a number: `{s}`"))),
    }
}

impl Bvh {
    /// Reads and parses a file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Bvh, BvhError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| BvhError {
            file: name.clone(),
            line: 0,
            message: format!("cannot read: {e}"),
        })?;
        let text = String::from_utf8_lossy(&bytes);
        Bvh::parse(&text, &name)
    }

    /// Parses BVH text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Bvh, BvhError> {
        let mut l = Lines::new(text, file);
        let (line, t) = l.next("HIERARCHY")?;
        if !t[0].eq_ignore_ascii_case("HIERARCHY") {
            return Err(l.err(line, format!("expected `HIERARCHY`, found `{}`", t[0])));
        }
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut num_channels = 0usize;
        // Stack of open blocks: Some(joint index) for a joint, None for an End Site.
        let mut stack: Vec<Option<usize>> = Vec::new();
        let mut saw_root = false;
        loop {
            let Some((line, t)) = l.peek().cloned() else {
                return Err(l.err(l.last_line(), "unexpected end of file inside HIERARCHY"));
            };
            let kw = t[0].to_ascii_uppercase();
            match kw.as_str() {
                "ROOT" | "JOINT" => {
                    l.pos += 1;
                    if kw == "ROOT" {
                        if saw_root || !stack.is_empty() {
                            return Err(
                                l.err(line, "a second ROOT (only one skeleton is supported)")
                            );
                        }
                        saw_root = true;
                    } else if stack.is_empty() {
                        return Err(l.err(line, "JOINT outside of ROOT"));
                    } else if matches!(stack.last(), Some(None)) {
                        return Err(l.err(line, "JOINT inside an End Site"));
                    }
                    let name = t[1..].join(" ");
                    if name.is_empty() {
                        return Err(l.err(line, format!("{kw} without a name")));
                    }
                    if joints.iter().any(|j| j.name == name) {
                        return Err(l.err(line, format!("duplicate joint name `{name}`")));
                    }
                    let (bl, b) = l.next("`{`")?;
                    if b[0] != "{" {
                        return Err(l.err(bl, format!("expected `{{` after {kw} {name}")));
                    }
                    let (ol, o) = l.next("OFFSET")?;
                    if !o[0].eq_ignore_ascii_case("OFFSET") || o.len() != 4 {
                        return Err(
                            l.err(ol, format!("expected `OFFSET x y z` for joint `{name}`"))
                        );
                    }
                    let offset = Vec3::new(
                        parse_f32(&l, ol, o[1], "OFFSET x")?,
                        parse_f32(&l, ol, o[2], "OFFSET y")?,
                        parse_f32(&l, ol, o[3], "OFFSET z")?,
                    );
                    let (cl, c) = l.next("CHANNELS")?;
                    if !c[0].eq_ignore_ascii_case("CHANNELS") || c.len() < 2 {
                        return Err(
                            l.err(cl, format!("expected `CHANNELS n ...` for joint `{name}`"))
                        );
                    }
                    let n: usize = c[1].parse().map_err(|_| {
                        l.err(cl, format!("channel count `{}` is not a number", c[1]))
                    })?;
                    if c.len() - 2 != n {
                        return Err(
                            l.err(cl, format!("CHANNELS says {n} but lists {}", c.len() - 2))
                        );
                    }
                    let mut channels = Vec::with_capacity(n);
                    for s in &c[2..] {
                        let ch = Channel::parse(s)
                            .ok_or_else(|| l.err(cl, format!("unknown channel `{s}`")))?;
                        if channels.contains(&ch) {
                            return Err(l.err(cl, format!("channel `{s}` listed twice")));
                        }
                        channels.push(ch);
                    }
                    let parent = stack.last().copied().flatten();
                    joints.push(BvhJoint {
                        name,
                        parent,
                        offset,
                        channels,
                        first_channel: num_channels,
                        end_site: None,
                        line,
                    });
                    num_channels += n;
                    stack.push(Some(joints.len() - 1));
                }
                "END" => {
                    l.pos += 1;
                    let owner = match stack.last() {
                        Some(Some(j)) => *j,
                        _ => return Err(l.err(line, "End Site outside of a joint")),
                    };
                    let (bl, b) = l.next("`{`")?;
                    if b[0] != "{" {
                        return Err(l.err(bl, "expected `{` after End Site"));
                    }
                    let (ol, o) = l.next("OFFSET")?;
                    if !o[0].eq_ignore_ascii_case("OFFSET") || o.len() != 4 {
                        return Err(l.err(ol, "expected `OFFSET x y z` in End Site"));
                    }
                    joints[owner].end_site = Some(Vec3::new(
                        parse_f32(&l, ol, o[1], "OFFSET x")?,
                        parse_f32(&l, ol, o[2], "OFFSET y")?,
                        parse_f32(&l, ol, o[3], "OFFSET z")?,
                    ));
                    stack.push(None);
                }
                "}" => {
                    l.pos += 1;
                    if stack.pop().is_none() {
                        return Err(l.err(line, "unbalanced `}`"));
                    }
                }
                "MOTION" => {
                    if !stack.is_empty() {
                        return Err(l.err(
                            line,
                            format!("MOTION before {} block(s) were closed", stack.len()),
                        ));
                    }
                    break;
                }
                _ => return Err(l.err(line, format!("unexpected `{}` in HIERARCHY", t[0]))),
            }
        }
        if joints.is_empty() {
            return Err(l.err(l.last_line(), "no ROOT joint"));
        }
        l.pos += 1; // MOTION
        let (fl, f) = l.next("`Frames: n`")?;
        if !f[0].eq_ignore_ascii_case("Frames:") || f.len() != 2 {
            return Err(l.err(fl, "expected `Frames: n`"));
        }
        let num_frames: usize = f[1]
            .parse()
            .map_err(|_| l.err(fl, format!("frame count `{}` is not a whole number", f[1])))?;
        let (tl, t) = l.next("`Frame Time: t`")?;
        if t.len() != 3
            || !t[0].eq_ignore_ascii_case("Frame")
            || !t[1].eq_ignore_ascii_case("Time:")
        {
            return Err(l.err(tl, "expected `Frame Time: seconds`"));
        }
        let frame_time: f64 = t[2]
            .parse()
            .map_err(|_| l.err(tl, format!("frame time `{}` is not a number", t[2])))?;
        if !(frame_time.is_finite() && frame_time > 0.0) {
            return Err(l.err(tl, format!("frame time must be positive, got {frame_time}")));
        }
        // reserve only what the file can hold: a frame count from a corrupt header (say
        // 10^12) must not allocate before the frames are read (found by the long fuzz run)
        let frames_left = l.lines.len().saturating_sub(l.pos);
        let mut motion =
            Vec::with_capacity(num_frames.min(frames_left).saturating_mul(num_channels));
        for frame in 0..num_frames {
            let (ml, m) = l
                .next(&format!("frame {} of {num_frames}", frame + 1))
                .map_err(|mut e| {
                    e.message =
                        format!("file ends after {frame} of {num_frames} frames (truncated?)");
                    e
                })?;
            if m.len() != num_channels {
                return Err(l.err(
                    ml,
                    format!(
                        "frame {} has {} values, expected {num_channels}",
                        frame + 1,
                        m.len()
                    ),
                ));
            }
            for s in m {
                motion.push(parse_f32(&l, ml, s, "channel value")?);
            }
        }
        if let Some((el, _)) = l.peek() {
            return Err(l.err(
                *el,
                format!("unexpected data after the {num_frames} declared frames"),
            ));
        }
        Ok(Bvh {
            joints,
            frame_time,
            num_frames,
            num_channels,
            motion,
        })
    }

    /// Index of the joint with this exact name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Channel values of one frame.
    pub fn frame(&self, frame: usize) -> &[f32] {
        &self.motion[frame * self.num_channels..(frame + 1) * self.num_channels]
    }

    /// Local rotation and translation of `joint` at `frame` (file units).
    pub fn local_transform(&self, frame: usize, joint: usize) -> (Quat, Vec3) {
        let j = &self.joints[joint];
        let values = &self.frame(frame)[j.first_channel..j.first_channel + j.channels.len()];
        let mut rot = Quat::IDENTITY;
        let mut pos = j.offset;
        let mut has_pos = false;
        let mut t = Vec3::ZERO;
        for (ch, &v) in j.channels.iter().zip(values) {
            let a = v.to_radians();
            match ch {
                Channel::Xrotation => rot *= Quat::from_rotation_x(a),
                Channel::Yrotation => rot *= Quat::from_rotation_y(a),
                Channel::Zrotation => rot *= Quat::from_rotation_z(a),
                Channel::Xposition => (t.x, has_pos) = (v, true),
                Channel::Yposition => (t.y, has_pos) = (v, true),
                Channel::Zposition => (t.z, has_pos) = (v, true),
            }
        }
        if has_pos {
            pos = t;
        }
        (rot.normalize(), pos)
    }

    /// Global rotations and positions of every joint at `frame` (file units), or of the rest
    /// pose (zero rotations, `OFFSET` translations) when `frame` is `None`.
    pub fn global_pose(&self, frame: Option<usize>) -> (Vec<Quat>, Vec<Vec3>) {
        let n = self.joints.len();
        let mut g = vec![Quat::IDENTITY; n];
        let mut p = vec![Vec3::ZERO; n];
        for (i, j) in self.joints.iter().enumerate() {
            let (r, t) = match frame {
                Some(f) => self.local_transform(f, i),
                None => (
                    Quat::IDENTITY,
                    if j.parent.is_some() {
                        j.offset
                    } else {
                        Vec3::ZERO
                    },
                ),
            };
            match j.parent {
                Some(pa) => {
                    g[i] = g[pa] * r;
                    p[i] = p[pa] + g[pa] * t;
                }
                None => {
                    g[i] = r;
                    p[i] = t;
                }
            }
        }
        (g, p)
    }

    /// Euler order of a joint's rotation channels, if it has exactly three.
    pub fn euler_order(&self, joint: usize) -> Option<EulerRot> {
        let r: Vec<Channel> = self.joints[joint]
            .channels
            .iter()
            .copied()
            .filter(|c| c.is_rotation())
            .collect();
        use Channel::*;
        Some(match r.as_slice() {
            [Xrotation, Yrotation, Zrotation] => EulerRot::XYZ,
            [Xrotation, Zrotation, Yrotation] => EulerRot::XZY,
            [Yrotation, Xrotation, Zrotation] => EulerRot::YXZ,
            [Yrotation, Zrotation, Xrotation] => EulerRot::YZX,
            [Zrotation, Xrotation, Yrotation] => EulerRot::ZXY,
            [Zrotation, Yrotation, Xrotation] => EulerRot::ZYX,
            _ => return None,
        })
    }
}

impl Bvh {
    /// A BVH with `joints` whose frames are given as local rotations (one per joint) and root
    /// translations; channel values are encoded in each joint's own channel order. Joints with
    /// position channels take them from `root_translation` (root) or their `OFFSET` (others).
    pub fn from_local_poses(
        joints: Vec<BvhJoint>,
        frame_time: f64,
        rotations: &[Vec<Quat>],
        root_translation: &[Vec3],
    ) -> Bvh {
        let mut first = 0;
        let mut joints = joints;
        for j in &mut joints {
            j.first_channel = first;
            first += j.channels.len();
        }
        let mut motion = Vec::with_capacity(rotations.len() * first);
        for (rots, root) in rotations.iter().zip(root_translation) {
            for (i, j) in joints.iter().enumerate() {
                let pos = if j.parent.is_none() { *root } else { j.offset };
                let euler = encode_rotation(&j.channels, rots[i]);
                let mut r = euler.iter();
                for ch in &j.channels {
                    motion.push(match ch {
                        Channel::Xposition => pos.x,
                        Channel::Yposition => pos.y,
                        Channel::Zposition => pos.z,
                        _ => *r.next().unwrap_or(&0.0),
                    });
                }
            }
        }
        Bvh {
            num_frames: rotations.len(),
            num_channels: first,
            joints,
            frame_time,
            motion,
        }
    }

    /// BVH text of this file (LF line ends, tabs, six decimals). Joints are written depth-first,
    /// so a file whose joints were not in that order is re-read with other joint indices.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::from("HIERARCHY\n");
        let children = |p: usize| {
            self.joints
                .iter()
                .enumerate()
                .filter(move |(_, j)| j.parent == Some(p))
                .map(|(i, _)| i)
        };
        fn write_joint(
            bvh: &Bvh,
            s: &mut String,
            i: usize,
            depth: usize,
            children: &dyn Fn(usize) -> Vec<usize>,
        ) {
            let ind = "\t".repeat(depth);
            let j = &bvh.joints[i];
            let kw = if j.parent.is_none() { "ROOT" } else { "JOINT" };
            let _ = writeln!(s, "{ind}{kw} {}\n{ind}{{", j.name);
            let _ = writeln!(
                s,
                "{ind}\tOFFSET {:.6} {:.6} {:.6}",
                j.offset.x, j.offset.y, j.offset.z
            );
            let names: Vec<&str> = j
                .channels
                .iter()
                .map(|c| match c {
                    Channel::Xposition => "Xposition",
                    Channel::Yposition => "Yposition",
                    Channel::Zposition => "Zposition",
                    Channel::Xrotation => "Xrotation",
                    Channel::Yrotation => "Yrotation",
                    Channel::Zrotation => "Zrotation",
                })
                .collect();
            let _ = writeln!(s, "{ind}\tCHANNELS {} {}", names.len(), names.join(" "));
            for c in children(i) {
                write_joint(bvh, s, c, depth + 1, children);
            }
            if let Some(e) = j.end_site {
                let _ = writeln!(
                    s,
                    "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {:.6} {:.6} {:.6}\n{ind}\t}}",
                    e.x, e.y, e.z
                );
            }
            let _ = writeln!(s, "{ind}}}");
        }
        let kids = |p: usize| children(p).collect::<Vec<_>>();
        // The hierarchy is written depth-first; a reader assigns channels in that order.
        let mut order = Vec::with_capacity(self.joints.len());
        fn dfs(i: usize, kids: &dyn Fn(usize) -> Vec<usize>, out: &mut Vec<usize>) {
            out.push(i);
            for c in kids(i) {
                dfs(c, kids, out);
            }
        }
        for (i, j) in self.joints.iter().enumerate() {
            if j.parent.is_none() {
                write_joint(self, &mut s, i, 0, &kids);
                dfs(i, &kids, &mut order);
            }
        }
        let _ = writeln!(
            s,
            "MOTION\nFrames: {}\nFrame Time: {:.8}",
            self.num_frames, self.frame_time
        );
        for f in 0..self.num_frames {
            let values = self.frame(f);
            let line: Vec<String> = order
                .iter()
                .flat_map(|&i| {
                    let j = &self.joints[i];
                    values[j.first_channel..j.first_channel + j.channels.len()].iter()
                })
                .map(|v| format!("{v:.6}"))
                .collect();
            let _ = writeln!(s, "{}", line.join(" "));
        }
        s
    }
}

/// Euler angles (degrees, in the order of the rotation channels listed) that compose to `q`.
pub fn encode_rotation(channels: &[Channel], q: Quat) -> Vec<f32> {
    let rot: Vec<Channel> = channels
        .iter()
        .copied()
        .filter(|c| c.is_rotation())
        .collect();
    use Channel::*;
    let order = match rot.as_slice() {
        [Xrotation, Yrotation, Zrotation] => EulerRot::XYZ,
        [Xrotation, Zrotation, Yrotation] => EulerRot::XZY,
        [Yrotation, Xrotation, Zrotation] => EulerRot::YXZ,
        [Yrotation, Zrotation, Xrotation] => EulerRot::YZX,
        [Zrotation, Xrotation, Yrotation] => EulerRot::ZXY,
        [Zrotation, Yrotation, Xrotation] => EulerRot::ZYX,
        _ => return vec![0.0; rot.len()],
    };
    let (a, b, c) = q.to_euler(order);
    vec![a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_joint(order: &str, values: &str) -> String {
        format!(
            "HIERARCHY\nROOT Hips\n{{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition {order}\n JOINT Child\n {{\n  OFFSET 0 10 0\n  CHANNELS 3 {order}\n  End Site\n  {{\n   OFFSET 0 5 0\n  }}\n }}\n}}\nMOTION\nFrames: 1\nFrame Time: 0.0083333\n{values}\n"
        )
    }

    #[test]
    fn every_rotation_order_composes_in_listed_order() {
        let (a, b, c) = (30.0f32, -45.0f32, 60.0f32);
        let axis = |ch: char, deg: f32| match ch {
            'X' => Quat::from_rotation_x(deg.to_radians()),
            'Y' => Quat::from_rotation_y(deg.to_radians()),
            _ => Quat::from_rotation_z(deg.to_radians()),
        };
        for order in ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"] {
            let chans: Vec<String> = order.chars().map(|c| format!("{c}rotation")).collect();
            let text = two_joint(&chans.join(" "), &format!("1 2 3 {a} {b} {c} {c} {b} {a}"));
            let bvh = Bvh::parse(&text, "t.bvh").unwrap();
            let o: Vec<char> = order.chars().collect();
            let (r0, t0) = bvh.local_transform(0, 0);
            let want0 = axis(o[0], a) * axis(o[1], b) * axis(o[2], c);
            assert!(
                r0.abs_diff_eq(want0, 1e-5) || r0.abs_diff_eq(-want0, 1e-5),
                "{order}"
            );
            assert_eq!(t0, Vec3::new(1.0, 2.0, 3.0));
            let (r1, t1) = bvh.local_transform(0, 1);
            let want1 = axis(o[0], c) * axis(o[1], b) * axis(o[2], a);
            assert!(
                r1.abs_diff_eq(want1, 1e-5) || r1.abs_diff_eq(-want1, 1e-5),
                "{order}"
            );
            assert_eq!(t1, Vec3::new(0.0, 10.0, 0.0));
            // the Euler decomposition glam reports agrees
            let e = bvh.euler_order(1).unwrap();
            let (x, y, z) = r1.to_euler(e);
            let back = Quat::from_euler(e, x, y, z);
            assert!(back.abs_diff_eq(r1, 1e-4) || back.abs_diff_eq(-r1, 1e-4));
            // global pose chains the child below the root
            let (g, p) = bvh.global_pose(Some(0));
            assert!(g[1].abs_diff_eq(r0 * r1, 1e-5));
            assert!(p[1].abs_diff_eq(
                Vec3::new(1.0, 2.0, 3.0) + r0 * Vec3::new(0.0, 10.0, 0.0),
                1e-4
            ));
            assert_eq!(bvh.joints[1].end_site, Some(Vec3::new(0.0, 5.0, 0.0)));
        }
    }

    #[test]
    fn writer_round_trips_every_order() {
        for order in ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"] {
            let chans: Vec<String> = order.chars().map(|c| format!("{c}rotation")).collect();
            let text = two_joint(&chans.join(" "), "1 2 3 10 20 30 40 50 60");
            let bvh = Bvh::parse(&text, "t.bvh").unwrap();
            let q = [
                Quat::from_euler(EulerRot::YXZ, 0.3, -1.1, 2.0),
                Quat::from_euler(EulerRot::XYZ, -0.2, 0.5, 2.9),
            ];
            let made = Bvh::from_local_poses(
                bvh.joints.clone(),
                0.01,
                &[q.to_vec()],
                &[Vec3::new(4.0, 5.0, 6.0)],
            );
            let back = Bvh::parse(&made.to_text(), "w.bvh").unwrap();
            for i in 0..2 {
                let (r, _) = back.local_transform(0, i);
                assert!(
                    r.abs_diff_eq(q[i], 1e-4) || r.abs_diff_eq(-q[i], 1e-4),
                    "{order} joint {i}: {r:?} vs {:?}",
                    q[i]
                );
            }
            assert_eq!(back.local_transform(0, 0).1, Vec3::new(4.0, 5.0, 6.0));
            assert_eq!(back.joints[1].end_site, bvh.joints[1].end_site);
        }
    }

    #[test]
    fn crlf_tabs_and_zero_frames() {
        let text = "HIERARCHY\r\nROOT\thip\r\n{\r\n\tOFFSET\t0 0 0\r\n\tCHANNELS 3 Zrotation Xrotation Yrotation\r\n}\r\nMOTION\r\nFrames:\t0\r\nFrame Time:\t0.0333\r\n";
        let bvh = Bvh::parse(text, "h.bvh").unwrap();
        assert_eq!(bvh.num_frames, 0);
        assert_eq!(bvh.joints[0].name, "hip");
    }

    fn err_of(text: &str) -> BvhError {
        Bvh::parse(text, "bad.bvh").unwrap_err()
    }

    #[test]
    fn malformed_files_name_file_and_line() {
        let good = two_joint("Zrotation Xrotation Yrotation", "0 0 0 0 0 0 0 0 0");
        assert!(Bvh::parse(&good, "ok.bvh").is_ok());
        // a frame with a missing value (line 20 is the frame line)
        let e = err_of(&good.replace("0 0 0 0 0 0 0 0 0", "0 0 0 0 0 0 0 0"));
        assert_eq!((e.file.as_str(), e.line), ("bad.bvh", 19));
        assert!(e.message.contains("8 values, expected 9"), "{e}");
        // a non-number
        let e = err_of(&good.replace("0 0 0 0 0 0 0 0 0", "0 0 0 0 zero 0 0 0 0"));
        assert_eq!(e.line, 19);
        assert!(e.to_string().starts_with("bad.bvh:19:"));
        // truncated: fewer frames than declared
        let e = err_of(&good.replace("Frames: 1", "Frames: 3"));
        assert!(e.message.contains("truncated"), "{e}");
        // unknown channel
        let e = err_of(&good.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"));
        assert_eq!(e.line, 9);
        // wrong channel count
        let e = err_of(&good.replace("CHANNELS 3 Z", "CHANNELS 4 Z"));
        assert!(e.message.contains("says 4 but lists 3"));
        // unbalanced braces
        let e = err_of(&good.replace(" }\n}\nMOTION", " }\nMOTION"));
        assert!(e.message.contains("closed"), "{e}");
        // bad frame time
        let e = err_of(&good.replace("0.0083333", "-1"));
        assert!(e.message.contains("positive"));
        // NaN value
        let e = err_of(&good.replace("0 0 0 0 0 0 0 0 0", "0 0 0 0 NaN 0 0 0 0"));
        assert!(e.message.contains("not finite"));
        // empty and garbage
        assert!(err_of("").message.contains("end of file"));
        assert_eq!(err_of("hello\n").line, 1);
        // missing OFFSET
        let e = err_of("HIERARCHY\nROOT a\n{\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\n");
        assert_eq!(e.line, 4);
        // trailing junk after frames
        let e = err_of(&format!("{good}1 2 3\n"));
        assert!(e.message.contains("after the 1 declared frames"));
        // duplicate joint names
        let e = err_of(&good.replace("JOINT Child", "JOINT Hips"));
        assert!(e.message.contains("duplicate"));
    }

    #[test]
    fn a_huge_frame_count_is_refused_without_allocating_for_it() {
        // found by the long fuzz run: `Frames: 274877906944` reserved 1.6 TB up front
        let text = two_joint("Zrotation Xrotation Yrotation", "0 0 0 0 0 0 0 0 0")
            .replace("Frames: 1", "Frames: 274877906944");
        let e = Bvh::parse(&text, "huge.bvh").unwrap_err().to_string();
        assert!(e.contains("huge.bvh") && e.contains("truncated"), "{e}");
        let text = two_joint("Zrotation Xrotation Yrotation", "0 0 0 0 0 0 0 0 0")
            .replace("Frames: 1", &format!("Frames: {}", usize::MAX));
        assert!(Bvh::parse(&text, "max.bvh").is_err());
    }

    #[test]
    fn missing_file_is_an_error() {
        let e = Bvh::from_path("/definitely/not/here.bvh").unwrap_err();
        assert!(e.to_string().contains("not/here.bvh"));
    }
}
