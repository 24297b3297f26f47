//! The humanoid from the skin's hierarchy and bind-pose geometry alone, for rigs whose names say
//! nothing (`Skeleton_torso_joint_1`, `leg_joint_L_2`, `Bone.003`):
//!
//! 1. **Limb pairs**: two sibling subtrees of the same size reaching about as far (±25 %) from
//!    their branch bone, apart from each other.
//! 2. **Legs, arms, head**: of every (legs, arms) choice with the arms' branch above or at the
//!    legs' and a third child of the arms' branch (the neck or head), the one the body's geometry
//!    agrees with best. Up is from the legs' lowest points to the top of the head; the legs must
//!    go down (12–70 % of the height: stylised characters have short legs), the arms sideways
//!    or down to 65° below horizontal (12–65 % of the height, wider apart than the feet), the head top the highest point. The
//!    product of how well each check holds is the **confidence** (1 = every check fully met).
//! 3. **Joints along each chain** by where they are: the knee and ankle are the pair of joints
//!    whose thigh and shin are most alike in length (SMPL's are within 5 %; stylised characters
//!    keep this while their feet and hands grow), the ankle near 90 % of the way from the hip
//!    down to the sole and best where the chain turns forward, a toe ahead of it; a clavicle
//!    when the first arm bone is short (under 30 % of the rest of the arm), then the elbow and
//!    wrist alike (upper arm ≈ forearm, the wrist near 74 % of the way to the fingertips, best
//!    where fingers branch); the neck and head on the chain above the arms' branch (the head at
//!    ≈58 % of the way to the top). Joints with no skinned vertices below them (`_end` leaves)
//!    are not chosen when the file has a mesh. Limbs and spines with fewer bones map what they have: a one-bone arm is a
//!    shoulder, a one-bone spine the chest.
//! 4. **Left and right** from the character's facing: the side words of the limbs' names if they
//!    say one (`_L`, `Right`), else the feet (toe bones, or the foot mesh, ahead of the ankles),
//!    else the glTF convention (a Y-up file faces +Z, a VRM 0.x file −Z, a Z-up file −Y).
//!
//! The measured fractions are SMPL's mean body's; the ranges allow twist bones in between.

use crate::source::CharacterSource;
use glam::Vec3;
use sage_body::NUM_JOINTS;

/// What the structure says.
#[derive(Clone, Debug, PartialEq)]
pub struct StructureMap {
    /// For each SMPL joint, the character joint found for it.
    pub bones: [Option<usize>; NUM_JOINTS],
    /// 0–1: the product of how well each check holds (see [`by_structure`]).
    pub confidence: f32,
    /// How left and right were told apart: `names`, `toes`, `the feet` or `the glTF convention`.
    pub sides_from: &'static str,
    /// The check that held least, with how well (`legs go down (0.40)`).
    pub weakest: String,
}

struct Geo {
    pos: Vec<Vec3>,
    children: Vec<Vec<usize>>,
    /// Every point of each joint's subtree: its joints and the vertices mostly skinned to them.
    points: Vec<Vec<Vec3>>,
    /// Joints in each joint's subtree (itself included).
    size: Vec<usize>,
}

/// The most vertices the geometry looks at (an even sample of a denser mesh): extremes and
/// fractions need no more, and the pair search stays fast on any mesh.
const MAX_VERTICES: usize = 4096;

/// The most limb pairs weighed (those reaching farthest): legs and arms are a body's longest
/// pairs; fingers, eyes and helpers come after.
const MAX_PAIRS: usize = 48;

impl Geo {
    fn new(src: &CharacterSource) -> Self {
        let n = src.joints.len();
        let pos: Vec<Vec3> = src
            .joints
            .iter()
            .map(|j| j.bind.translation.into())
            .collect();
        let mut children = vec![Vec::new(); n];
        for (k, j) in src.joints.iter().enumerate() {
            if let Some(p) = j.parent {
                children[p].push(k);
            }
        }
        let mut own: Vec<Vec<Vec3>> = (0..n).map(|k| vec![pos[k]]).collect();
        let stride = src.vertices.len().div_ceil(MAX_VERTICES).max(1);
        for v in src.vertices.iter().step_by(stride) {
            if v.joint < n && v.position.is_finite() {
                own[v.joint].push(v.position);
            }
        }
        // parents come before children: children's points are added to their parents, last
        // joint first
        let mut points = own;
        let mut size = vec![1usize; n];
        for k in (0..n).rev() {
            if let Some(p) = src.joints[k].parent.filter(|&p| p < k) {
                let add = points[k].clone();
                points[p].extend(add);
                size[p] += size[k];
            }
        }
        Self {
            pos,
            children,
            points,
            size,
        }
    }

    /// The point of `k`'s subtree farthest from `from`.
    fn far(&self, k: usize, from: Vec3) -> Vec3 {
        self.points[k]
            .iter()
            .copied()
            .max_by(|a, b| (*a - from).length().total_cmp(&(*b - from).length()))
            .unwrap_or(self.pos[k])
    }

    fn size(&self, k: usize) -> usize {
        self.size[k]
    }

    /// `k` and, repeatedly, the child whose subtree reaches farthest.
    fn chain(&self, k: usize) -> Vec<usize> {
        let mut out = vec![k];
        let mut x = k;
        while let Some(&c) = self.children[x].iter().max_by(|&&a, &&b| {
            let ra = (self.far(a, self.pos[x]) - self.pos[x]).length();
            let rb = (self.far(b, self.pos[x]) - self.pos[x]).length();
            ra.total_cmp(&rb)
        }) {
            out.push(c);
            x = c;
        }
        out
    }
}

/// 1 inside `[lo, hi]`, falling linearly to 0 at `soft` beyond either end.
fn within(x: f32, lo: f32, hi: f32, soft: f32) -> f32 {
    if x < lo {
        (1.0 - (lo - x) / soft).max(0.0)
    } else if x > hi {
        (1.0 - (x - hi) / soft).max(0.0)
    } else {
        1.0
    }
}

#[derive(Clone, Copy, Debug)]
struct Pair {
    branch: usize,
    a: usize,
    b: usize,
    similar: f32,
}

/// The side a name's words say (`true` = left).
fn name_side(name: &str) -> Option<bool> {
    let words = super::names::name_words(name);
    let l = words.iter().any(|w| w == "l" || w == "left");
    let r = words.iter().any(|w| w == "r" || w == "right");
    match (l, r) {
        (true, false) => Some(true),
        (false, true) => Some(false),
        _ => None,
    }
}

/// The joint of `chain` (after index `after`) whose fraction is closest to `want` within
/// `[lo, hi]`, preferring joints `prefer` accepts.
fn pick(
    chain: &[usize],
    after: usize,
    frac: impl Fn(usize) -> f32,
    (lo, want, hi): (f32, f32, f32),
    prefer: impl Fn(usize) -> bool,
) -> Option<usize> {
    let inside: Vec<usize> = chain
        .iter()
        .skip(after + 1)
        .copied()
        .filter(|&k| (lo..=hi).contains(&frac(k)))
        .collect();
    let best = |c: &mut dyn Iterator<Item = usize>| {
        c.min_by(|&a, &b| (frac(a) - want).abs().total_cmp(&(frac(b) - want).abs()))
    };
    best(&mut inside.iter().copied().filter(|&k| prefer(k)))
        .or_else(|| best(&mut inside.iter().copied()))
}

/// Finds the humanoid from the skin's hierarchy and bind pose alone (names ignored, except
/// for which side is left; see [the module docs](self)); `Err` says why not.
pub fn by_structure(src: &CharacterSource) -> Result<StructureMap, String> {
    let n = src.joints.len();
    if n < 6 {
        return Err(format!("{n} skin joints are too few for a body"));
    }
    let g = Geo::new(src);
    // 1. limb pairs
    let mut pairs = Vec::new();
    for b in 0..n {
        // (of a joint with very many children, the 24 reaching farthest)
        let mut kids = g.children[b].clone();
        if kids.len() > 24 {
            let f = g.pos[b];
            kids.sort_by(|&x, &y| {
                (g.far(y, f) - f)
                    .length()
                    .total_cmp(&(g.far(x, f) - f).length())
            });
            kids.truncate(24);
        }
        for (i, &x) in kids.iter().enumerate() {
            for &y in &kids[i + 1..] {
                let (sx, sy) = (g.size(x), g.size(y));
                if sx.abs_diff(sy) > sx.max(sy) / 5 {
                    continue;
                }
                let from = g.pos[b];
                let (tx, ty) = (g.far(x, from), g.far(y, from));
                let (rx, ry) = ((tx - from).length(), (ty - from).length());
                if rx <= 0.0 || ry <= 0.0 {
                    continue;
                }
                let ratio = rx.min(ry) / rx.max(ry);
                if ratio < 0.75 || (tx - ty).length() < 0.1 * rx.max(ry) {
                    continue;
                }
                pairs.push(Pair {
                    branch: b,
                    a: x,
                    b: y,
                    similar: within(ratio, 0.9, 1.0, 0.15),
                });
            }
        }
    }
    if pairs.len() < 2 {
        return Err("no two pairs of matching limbs in the hierarchy".into());
    }
    let reach = |p: &Pair| {
        let f = g.pos[p.branch];
        (g.far(p.a, f) - f).length() + (g.far(p.b, f) - f).length()
    };
    pairs.sort_by(|x, y| reach(y).total_cmp(&reach(x)));
    pairs.truncate(MAX_PAIRS);
    // 2. legs, arms, head
    struct Choice {
        legs: Pair,
        arms: Pair,
        head: usize,
        up: Vec3,
        height: f32,
        score: f32,
        checks: Vec<(&'static str, f32)>,
    }
    let mut best: Option<Choice> = None;
    for legs in &pairs {
        for arms in &pairs {
            let in_legs = |k: usize| src.descends_from(k, legs.a) || src.descends_from(k, legs.b);
            if arms.branch == legs.a
                || in_legs(arms.branch)
                || !src.descends_from(arms.branch, legs.branch)
            {
                continue;
            }
            if std::ptr::eq(legs, arms) {
                continue;
            }
            let Some(head) = g.children[arms.branch]
                .iter()
                .copied()
                .filter(|&c| {
                    c != arms.a && c != arms.b && !in_legs(c) && c != legs.a && c != legs.b
                })
                .max_by(|&a, &b| {
                    let f = g.pos[arms.branch];
                    (g.far(a, f) - f)
                        .length()
                        .total_cmp(&(g.far(b, f) - f).length())
                })
            else {
                continue;
            };
            let lb = g.pos[legs.branch];
            let (la, lbt) = (g.far(legs.a, lb), g.far(legs.b, lb));
            let feet = 0.5 * (la + lbt);
            let top = g.far(head, feet);
            let up = (top - feet).normalize_or_zero();
            let height = (top - feet).dot(up);
            if up == Vec3::ZERO || height <= 0.0 {
                continue;
            }
            let mut checks: Vec<(&'static str, f32)> =
                vec![("legs alike", legs.similar), ("arms alike", arms.similar)];
            for t in [la, lbt] {
                let d = (t - lb).normalize_or_zero().dot(-up);
                checks.push(("legs go down", within(d, 0.7, 1.0, 0.3)));
                checks.push((
                    "legs 12-70 % of the height",
                    within((lb - t).dot(up) / height, 0.12, 0.7, 0.1),
                ));
            }
            let ab = g.pos[arms.branch];
            let (ta, tb) = (g.far(arms.a, ab), g.far(arms.b, ab));
            for (root, t) in [(arms.a, ta), (arms.b, tb)] {
                let d = (t - g.pos[root]).normalize_or_zero();
                let below = d.dot(-up).clamp(-1.0, 1.0).asin().to_degrees();
                checks.push(("arms sideways or down", within(below, -15.0, 65.0, 15.0)));
                checks.push((
                    "arms 12-65 % of the height",
                    within((t - ab).length() / height, 0.12, 0.65, 0.1),
                ));
            }
            checks.push((
                "hands wider apart than the feet",
                within(
                    (ta - tb).length() / (la - lbt).length().max(1e-6),
                    1.5,
                    f32::MAX,
                    1.0,
                ),
            ));
            let highest = g.points[legs.branch]
                .iter()
                .map(|p| (*p - feet).dot(up))
                .fold(f32::MIN, f32::max);
            checks.push((
                "the head on top",
                within(height / highest.max(1e-6), 0.97, 1.0, 0.2),
            ));
            checks.push((
                "arms above the legs",
                within((ab - lb).dot(up) / height, 0.0, 0.5, 0.1),
            ));
            let score: f32 = checks.iter().map(|c| c.1).product();
            if best.as_ref().is_none_or(|b| score > b.score) {
                best = Some(Choice {
                    legs: *legs,
                    arms: *arms,
                    head,
                    up,
                    height,
                    score,
                    checks,
                });
            }
        }
    }
    let Some(c) = best else {
        return Err("no pair of legs with a pair of arms and a head above them".into());
    };
    let (up, height) = (c.up, c.height);
    let h = |k: usize| g.pos[k].dot(up);
    // a joint with vertices of its own (an `_end` leaf has none), when the file has a mesh
    let skinned = |k: usize| src.vertices.is_empty() || g.points[k].len() > g.size(k);

    // 3. joints along each chain: legs
    let leg = |root: usize| {
        let chain = g.chain(root);
        let sole = g.points[root]
            .iter()
            .map(|p| p.dot(up))
            .fold(f32::INFINITY, f32::min);
        let mut i = 0;
        if chain.len() > 1 {
            let d = (g.pos[chain[1]] - g.pos[chain[0]]).normalize_or_zero();
            if d.dot(up).abs() < 0.5 {
                i = 1; // a sideways pelvis bone before the thigh
            }
        }
        let hip = chain[i];
        let span = (h(hip) - sole).max(1e-6);
        let f = |k: usize| (h(hip) - h(k)) / span;
        // the knee and ankle: the pair whose thigh and shin are most alike (SMPL's are within
        // 5 %), the ankle near 90 % of the way down, best where the foot turns forward
        // the chain turns forward after x: its next bone is over 30° from vertical
        let flat_next = |x: usize| {
            chain.get(x + 1).is_some_and(|&t| {
                (g.pos[t] - g.pos[chain[x]])
                    .normalize_or_zero()
                    .dot(up)
                    .abs()
                    < 0.87
            })
        };
        let len = |a: usize, b: usize| (g.pos[chain[b]] - g.pos[chain[a]]).length().max(1e-9);
        let mut best: Option<(f32, usize, usize)> = None;
        for kx in i + 1..chain.len() {
            for ax in kx + 1..chain.len() {
                let (k, a) = (chain[kx], chain[ax]);
                if !(skinned(k) && skinned(a) && (0.2..=0.75).contains(&f(k))) || f(a) < 0.6 {
                    continue;
                }
                let cost = (len(i, kx) / len(kx, ax)).ln().abs() + 0.5 * (f(a) - 0.9).abs()
                    - if flat_next(ax) { 0.4 } else { 0.0 };
                if best.is_none_or(|b| cost < b.0) {
                    best = Some((cost, k, a));
                }
            }
        }
        let (knee, ankle) = match best {
            Some((_, k, a)) => (Some(k), Some(a)),
            None => (pick(&chain, i, f, (0.3, 0.45, 0.65), skinned), None),
        };
        let toe = ankle.and_then(|a| {
            let at = chain.iter().position(|&x| x == a).unwrap();
            chain.get(at + 1).copied().filter(|&t| {
                let d = g.pos[t] - g.pos[a];
                skinned(t) && (d - up * d.dot(up)).length() > 0.03 * height && f(t) >= f(a) - 0.05
            })
        });
        [Some(hip), knee, ankle, toe]
    };
    let arm = |root: usize| {
        let chain = g.chain(root);
        let far = g.far(root, g.pos[c.arms.branch]);
        let mut i = 0;
        if chain.len() > 1
            && (g.pos[chain[1]] - g.pos[chain[0]]).length() < 0.3 * (far - g.pos[chain[1]]).length()
        {
            i = 1;
        }
        let shoulder = chain[i];
        let axis = far - g.pos[shoulder];
        let frac =
            |k: usize| (g.pos[k] - g.pos[shoulder]).dot(axis) / axis.length_squared().max(1e-12);
        // the elbow and wrist: the pair whose upper arm and forearm are most alike (SMPL's
        // within 5 %), the wrist near 74 % of the way to the fingertips, best where fingers branch
        let len = |a: usize, b: usize| (g.pos[chain[b]] - g.pos[chain[a]]).length().max(1e-9);
        let mut best: Option<(f32, usize, usize)> = None;
        for ex in i + 1..chain.len() {
            for wx in ex + 1..chain.len() {
                let (e, w) = (chain[ex], chain[wx]);
                if !(skinned(e) && skinned(w) && (0.15..=0.6).contains(&frac(e))) || frac(w) < 0.45
                {
                    continue;
                }
                // of co-located joints (a wrist and a zero-length hand) the upper one
                let tiny = 0.02 * axis.length();
                if len(wx - 1, wx) < tiny || len(ex - 1, ex) < tiny {
                    continue;
                }
                let branches = g.children[w].len() >= 2
                    || chain
                        .get(wx + 1)
                        .is_some_and(|&h| len(wx, wx + 1) < tiny && g.children[h].len() >= 2);
                let cost = (len(i, ex) / len(ex, wx) / 1.05).ln().abs()
                    + 0.5 * (frac(w) - 0.74).abs()
                    - if branches { 0.1 } else { 0.0 };
                if best.is_none_or(|b| cost < b.0) {
                    best = Some((cost, e, w));
                }
            }
        }
        let (elbow, wrist) = match best {
            Some((_, e, w)) => (Some(e), Some(w)),
            None => (pick(&chain, i, frac, (0.25, 0.38, 0.55), skinned), None),
        };
        [(i == 1).then_some(chain[0]), Some(shoulder), elbow, wrist]
    };
    let (la, lb) = (leg(c.legs.a), leg(c.legs.b));
    let (aa, ab) = (arm(c.arms.a), arm(c.arms.b));

    // 4. left and right
    let lateral = |x: usize, y: usize| g.pos[x] - g.pos[y];
    let named = [(c.legs.a, c.legs.b), (c.arms.a, c.arms.b)]
        .iter()
        .filter_map(|&(x, y)| {
            let (sx, sy) = (
                name_side(&src.joints[x].name),
                name_side(&src.joints[y].name),
            );
            match (sx, sy) {
                (Some(p), Some(q)) if p != q => Some(p),
                (Some(p), None) => Some(p),
                (None, Some(q)) => Some(!q),
                _ => None,
            }
        })
        .collect::<Vec<bool>>();
    let flat = |v: Vec3| v - up * v.dot(up);
    // forward: toes ahead of the ankles, else the foot mesh ahead of the ankles
    let mut fwd = Vec3::ZERO;
    for l in [la, lb] {
        if let (Some(a), Some(t)) = (l[2], l[3]) {
            fwd += flat(g.pos[t] - g.pos[a]).normalize_or_zero();
        }
    }
    let mut sides_from = "toes";
    if fwd.length() < 0.5 {
        fwd = Vec3::ZERO;
        sides_from = "the feet";
        for (root, l) in [(c.legs.a, la), (c.legs.b, lb)] {
            let sole = g.points[root]
                .iter()
                .map(|p| p.dot(up))
                .fold(f32::INFINITY, f32::min);
            let low: Vec<Vec3> = g.points[root]
                .iter()
                .copied()
                .filter(|p| p.dot(up) < sole + 0.05 * height)
                .collect();
            let Some(k) = l[2].or(l[1]).or(l[0]) else {
                continue;
            };
            if low.len() >= 3 {
                let centre = low.iter().copied().sum::<Vec3>() / low.len() as f32;
                let d = flat(centre - g.pos[k]);
                if d.length() > 0.02 * height {
                    fwd += d.normalize();
                }
            }
        }
    }
    if fwd.length() < 0.5 {
        sides_from = "the glTF convention";
        fwd = if up.y.abs() >= up.z.abs() {
            if src.vrm_version == Some(0) {
                Vec3::NEG_Z
            } else {
                Vec3::Z
            }
        } else {
            Vec3::NEG_Y * up.z.signum()
        };
        fwd = flat(fwd);
    }
    let left = up.cross(fwd.normalize_or_zero()).normalize_or_zero();
    let a_is_left = |x: usize, y: usize| lateral(x, y).dot(left) > 0.0;
    let legs_left = if let Some(&s) = named.first() {
        sides_from = "names";
        // the named pair (legs first) says which of its two is left
        if name_side(&src.joints[c.legs.a].name).is_some()
            || name_side(&src.joints[c.legs.b].name).is_some()
        {
            s
        } else {
            // only the arms are named: the leg on the named left arm's side
            let arm_left_is_a = s;
            let arm_left = if arm_left_is_a { c.arms.a } else { c.arms.b };
            let arm_right = if arm_left_is_a { c.arms.b } else { c.arms.a };
            lateral(c.legs.a, c.legs.b).dot(lateral(arm_left, arm_right)) > 0.0
        }
    } else {
        a_is_left(c.legs.a, c.legs.b)
    };
    let (ll, lr) = if legs_left { (la, lb) } else { (lb, la) };
    let arms_left = lateral(c.arms.a, c.arms.b).dot(lateral(
        if legs_left { c.legs.a } else { c.legs.b },
        if legs_left { c.legs.b } else { c.legs.a },
    )) > 0.0;
    let (al, ar) = if arms_left { (aa, ab) } else { (ab, aa) };

    let mut bones = [None; NUM_JOINTS];
    bones[0] = Some(c.legs.branch);
    for (l, [hip, knee, ankle, toe]) in [(true, ll), (false, lr)] {
        let o = usize::from(!l);
        bones[1 + o] = hip;
        bones[4 + o] = knee;
        bones[7 + o] = ankle;
        bones[10 + o] = toe;
    }
    for (l, [clav, shoulder, elbow, wrist]) in [(true, al), (false, ar)] {
        let o = usize::from(!l);
        bones[13 + o] = clav;
        bones[16 + o] = shoulder;
        bones[18 + o] = elbow;
        bones[20 + o] = wrist;
    }
    if c.arms.branch != c.legs.branch {
        bones[9] = Some(c.arms.branch);
    }
    // neck and head above the arms' branch
    let chain = g.chain(c.head);
    let base = h(c.arms.branch);
    let top = g.far(c.head, g.pos[c.arms.branch]).dot(up);
    let fh = |k: usize| (h(k) - base) / (top - base).max(1e-6);
    let head = pick(&chain, 0, fh, (0.3, 0.58, 0.85), skinned)
        .filter(|_| chain.len() > 1)
        .unwrap_or(chain[0]);
    bones[15] = Some(head);
    if head != chain[0] {
        bones[12] = Some(chain[0]);
    }
    let weakest = c
        .checks
        .iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|c| format!("{} ({:.2})", c.0, c.1))
        .unwrap_or_default();
    Ok(StructureMap {
        bones,
        confidence: c.score,
        sides_from,
        weakest,
    })
}
