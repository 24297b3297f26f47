//! The feet stage of [`Solver::solve`]: the model's contacts and foot locks, the locomotion
//! state from the head tracker and the stances it plans, the stride warp, the lean and heel
//! raise a planted foot needs, the pelvis drop, the leg IK, and no joint below the ground.

use crate::locomotion::{self, Locomotion};
use crate::stance::{self, StanceView};
use crate::{ARMS, LEGS, SolveInput, SolveSettings, Solver, leg_reach};
use glam::{Quat, Vec3};
use sage_body::ground::Ground;
use sage_body::ik::{Chain, IkTarget, solve_two_bone};
use sage_body::{Joint, NUM_JOINTS, forward_kinematics};

/// What the feet stage changes of the pose being solved.
pub(crate) struct FeetPose {
    /// Global rotations (Y-up world).
    pub g: [Quat; NUM_JOINTS],
    /// Joint positions.
    pub p: [Vec3; NUM_JOINTS],
    /// The pelvis position.
    pub pelvis: Vec3,
    /// How far the pelvis was lowered (negative: raised).
    pub pelvis_drop: f32,
    /// The locomotion state this step.
    pub locomotion: Locomotion,
    /// Which feet are reported planted.
    pub contact_out: [bool; 2],
}

impl Solver {
    /// The feet stage (see the module docs) on `pose`, for [`Solver::solve`].
    pub(crate) fn feet(
        &mut self,
        input: &SolveInput,
        ground: &dyn Ground,
        s: &SolveSettings,
        scale: f32,
        dt: f32,
        pose: &mut FeetPose,
    ) {
        let FeetPose {
            g,
            p,
            pelvis,
            pelvis_drop,
            locomotion,
            contact_out,
        } = pose;
        let mut ankle_targets = [Vec3::ZERO; 2];
        let mut ankle_rots = [Quat::IDENTITY; 2];
        let mut stance_view = None;
        // the model's toes, brought down if the lower one floats
        let mut toes = LEGS.map(|l| p[l[3].index()]);
        let float = toes
            .iter()
            .map(|t| t.y - ground.height(t.x, t.z) - input.feet.toe)
            .fold(f32::INFINITY, f32::min);
        let max_float = s.max_float * scale;
        if s.ground_feet && float > 0.0 && float < 1.5 * max_float {
            // all of it up to max_float, then less and less up to 1.5 times that: a foot rising
            // through the threshold (a step up, a jump) is let go smoothly, not in one step
            // (a hard threshold snapped the legs by up to max_float from one step to the next)
            let u = ((float - max_float) / (0.5 * max_float)).clamp(0.0, 1.0);
            let lower = float * (1.0 - u * u * (3.0 - 2.0 * u));
            for t in toes.iter_mut() {
                t.y -= lower;
            }
        }
        // the locomotion state from the head tracker
        let head = input
            .head
            .filter(|h| h.position.is_finite() && h.rotation.is_finite());
        let loco = &s.locomotion;
        // the most the pelvis drops for a planted stance's feet
        let stand_drop = s.max_pelvis_drop.max(loco.stand_pelvis_drop);
        if let Some(h) = head.filter(|_| loco.enabled) {
            let rest =
                forward_kinematics(input.skeleton, &[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO)
                    .positions;
            let standing =
                rest[Joint::Head.index()].y - rest[10].y.min(rest[11].y) + input.feet.toe;
            let gy = ground.height(h.position.x, h.position.z);
            let body = if loco.pelvis_speed { p[0] } else { h.position };
            *locomotion = self
                .locomotion
                .update(h.position, h.rotation, body, gy, standing, dt, scale, loco);
            let hd = rest[0];
            stance_view = Some(StanceView {
                pelvis: p[0],
                body_yaw: locomotion::yaw_of(g[0]),
                model_toes: [0, 1].map(|k| {
                    let t = toes[k];
                    let a = LEGS[k][2].index();
                    (
                        Vec3::new(t.x, ground.height(t.x, t.z) + input.feet.toe, t.z),
                        g[a],
                    )
                }),
                rest_toes: [10, 11].map(|j| Vec3::new(rest[j].x - hd.x, 0.0, rest[j].z - hd.z)),
                toe_offsets: [10, 11].map(|j| input.skeleton.offsets[j]),
                hips: [0, 1].map(|k| {
                    let hip = LEGS[k][0].index();
                    let reach = leg_reach(p, k, s.leg_ik.soft);
                    // the pelvis may drop to keep a planted foot in reach
                    (p[hip], reach + stand_drop * scale)
                }),
                avatar_scale: scale,
                lead: Vec3::ZERO,
                gait: false,
            });
        }
        // walking by the locomotion state (without it, or without the head it is read from,
        // `locomotion` stays `Walking` but the feet follow the model's contacts, as the solve
        // was before the state)
        let walking = loco.enabled && head.is_some() && *locomotion == Locomotion::Walking;
        // a walk whose model feet never plant (they glide): procedural steps, led by the
        // body's velocity, instead of the model's
        let glide = walking && loco.glide_time > 0.0 && self.model_free > loco.glide_time as f64;
        // a walk on procedural steps timed by the head's footfalls
        let gait = walking && loco.phase_gait;
        if !gait {
            self.gait_lift = [None; 2];
        }
        if (glide || gait)
            && let Some(v) = stance_view.as_mut()
        {
            v.gait = gait;
            v.lead = self.locomotion.velocity() * loco.step_time;
            // on the move a foot steps before the leg needs the pelvis lowered
            if !gait {
                for h in v.hips.iter_mut() {
                    h.1 -= stand_drop * scale;
                }
            }
        }
        let planted = (locomotion.planted() || glide || gait)
            && stance_view.is_some()
            && (self.locomotion.warm() || loco.plant_cold);
        // phase-timed contacts while walking: a foot's contact starts at its footfall (read
        // from the head) and ends a little after the other foot's
        let phase_walk = loco.phase_steps && !gait && walking;
        // contacts from the feet's swing while walking
        // (not while the feet take procedural steps: `glide_time`, `phase_gait`)
        let reach_walk = loco.reach_contacts && !gait && !glide && !phase_walk && walking;
        if phase_walk {
            let now = self.locomotion.time();
            if let Some(f) = self.locomotion.footfall() {
                self.phase[f.side] = true;
                self.toe_off[f.side] = None;
                self.toe_off[1 - f.side] = Some(now + loco.toe_off_delay as f64);
            }
            for k in 0..2 {
                if self.toe_off[k].is_some_and(|t| now >= t) {
                    self.phase[k] = false;
                    self.toe_off[k] = None;
                }
            }
        }
        // longer strides while walking: the model's stance feet move back at the body's speed
        if loco.enabled && loco.stride_warp && !gait {
            let v = self.locomotion.velocity();
            let f = self.warp.stride_scale(v.length(), loco.max_stride_scale);
            if f > 1.0 {
                let travel = v.normalize_or_zero();
                for (k, t) in toes.iter_mut().enumerate() {
                    *t += self.warp.stride_offset(k, *t, p[0], travel, f);
                }
            }
        }
        let mut lock_params = s.lock;
        if phase_walk || reach_walk {
            // a phase-timed plant may be far from the model's foot: ease, do not let go
            lock_params.max_drift = loco.walk_max_drift;
        }
        if reach_walk {
            lock_params.ease_out = loco.walk_ease_out;
            lock_params.drift_ease_out = loco.walk_drift_ease;
        }
        let mut model_targets = [(Vec3::ZERO, Quat::IDENTITY, Vec3::ZERO); 2];
        let mut model_contact = [false; 2];
        let mut model_any = false;
        let mut held = [true; 2];
        for (side, leg) in LEGS.iter().enumerate() {
            let [_, _, ankle, toe] = leg.map(|j| j.index());
            let model_toe = toes[side];
            let ground_toe = ground.height(model_toe.x, model_toe.z);
            let h = model_toe.y - ground_toe - input.feet.toe;
            let mut contact = self.contacts[side].update(model_toe, h, dt, scale, &s.contact);
            if phase_walk {
                contact = self.phase[side];
            } else if reach_walk {
                contact = self.warp.stance()[side];
                self.phase[side] = contact;
                self.toe_off[side] = None;
            } else {
                self.phase[side] = contact;
                self.toe_off[side] = None;
            }
            model_contact[side] = contact;
            model_any |= self.contacts[side].in_contact;
            let plant = Vec3::new(model_toe.x, ground_toe + input.feet.toe, model_toe.z);
            let locked =
                self.locks[side].update(contact, model_toe, plant, dt, scale, &lock_params);
            // walking on the feet's swing, a foot is reported planted only while its lock
            // holds it (not while it eases in or out: the foot moves then)
            if reach_walk {
                held[side] = self.locks[side].holds();
            }
            let mut toe_t = model_toe.lerp(locked, s.foot_weight.clamp(0.0, 1.0));
            toe_t.y = toe_t
                .y
                .max(ground.height(toe_t.x, toe_t.z) + input.feet.toe);
            model_targets[side] = (toe_t, g[ankle], p[ankle] - p[toe]);
        }
        self.model_free = if model_any {
            0.0
        } else {
            self.model_free + dt as f64
        };
        let ground_toe = |q: Vec3| ground.height(q.x, q.z) + input.feet.toe;
        let mut stance_targets = None;
        let mut lean_target = Vec3::ZERO;
        let head_p = p[Joint::Head.index()];
        let (lean_most, lean_speed) = loco.lean_limit(self.locomotion.head_speed());
        if planted && let Some(v) = stance_view.as_mut() {
            if !self.stance.active() {
                self.stance.begin(
                    self.last_feet,
                    self.last_contact,
                    s.contact.on_height * scale,
                    v,
                    loco,
                    &ground_toe,
                );
            }
            if gait {
                self.gait_steps(v, loco, &ground_toe);
            } else {
                // the lean the feet need; the steps are judged with it
                lean_target = self.stance.lean(v, head_p, lean_most, loco);
            }
            let r = stance::lean_rotation(head_p, v.pelvis, lean_target);
            v.pelvis = head_p + r * (v.pelvis - head_p);
            for h in v.hips.iter_mut() {
                h.0 = head_p + r * (h.0 - head_p);
            }
            stance_targets = Some(self.stance.update(dt, v, loco, &ground_toe));
        } else if self.stance.active() {
            self.stance.end(loco.step_height * scale);
        }
        // the lean shown follows what is needed at `lean_speed` (and eases out off a stance)
        let step = lean_speed.max(0.0) * scale * dt;
        let d = lean_target - self.lean;
        self.lean = if d.length() <= step {
            lean_target
        } else {
            self.lean + d * (step / d.length())
        };
        if self.lean.length_squared() > 1e-12 {
            let r = stance::lean_rotation(head_p, p[0], self.lean);
            for j in 0..NUM_JOINTS {
                p[j] = head_p + r * (p[j] - head_p);
                g[j] = (r * g[j]).normalize();
            }
            *pelvis = p[0];
        }
        let fw = s.foot_weight.clamp(0.0, 1.0);
        for (side, leg) in LEGS.iter().enumerate() {
            let [_, _, _, toe] = leg.map(|j| j.index());
            let (model_toe_t, model_rot, model_ankle_off) = model_targets[side];
            let (rot, mut ankle_t) = if let Some(t) = stance_targets {
                let (tp, tq) = t[side];
                let toe_t = toes[side].lerp(tp, fw);
                let rot = g[LEGS[side][2].index()].slerp(tq, fw).normalize();
                contact_out[side] =
                    matches!(self.stance.feet[side], stance::FootPlan::Planted { .. });
                (rot, toe_t - rot * input.skeleton.offsets[toe])
            } else if let Some((rp, rq, w)) = self.stance.release[side] {
                // leaving a stance: ease from the planted foot into the model's
                let w = (w + dt / 0.25).min(1.0);
                self.stance.release[side] = (w < 1.0).then_some((rp, rq, w));
                let e = w * w * (3.0 - 2.0 * w);
                let toe_t = rp.lerp(model_toe_t, e);
                let rot = rq.slerp(model_rot, e).normalize();
                // the foot is moving to the model's: not planted
                contact_out[side] = false;
                (rot, toe_t - rot * input.skeleton.offsets[toe])
            } else {
                contact_out[side] = model_contact[side] && held[side];
                (model_rot, model_toe_t + model_ankle_off)
            };
            let lift =
                (ground.height(ankle_t.x, ankle_t.z) + input.feet.ankle - ankle_t.y).max(0.0);
            ankle_t.y += lift;
            ankle_targets[side] = ankle_t;
            ankle_rots[side] = rot;
        }
        // a planted foot out of reach rolls onto its toes before the pelvis is lowered
        // (which would take the head off its tracker). Standing, the raise holds still
        // until what is needed leaves a band around it (so sway and tracker noise do not
        // move the ankles; the pelvis drop covers the difference); a walk's follows at once
        // Walking on the feet's swing (`reach_contacts`), a stance foot left behind rolls
        // onto its toes as a walker's trailing foot does (`gait_heel_raise`, at once)
        let walk_heel = reach_walk && loco.walk_heel_raise;
        if stance_targets.is_some() || walk_heel {
            for (side, leg) in LEGS.iter().enumerate() {
                let [hip, _, _, toe] = leg.map(|j| j.index());
                let reach = leg_reach(p, side, s.leg_ik.soft) - 1e-4;
                let toe_t = ankle_targets[side] + ankle_rots[side] * input.skeleton.offsets[toe];
                let at_once = gait || walk_heel;
                let most = if at_once {
                    loco.gait_heel_raise
                } else {
                    loco.heel_raise
                };
                // standing, only what the pelvis drop cannot do (`heel_first` off)
                let from = if at_once || loco.heel_first {
                    p[hip]
                } else {
                    p[hip] - Vec3::Y * (stand_drop * scale)
                };
                let need = stance::heel_raise_angle(from, ankle_targets[side], toe_t, reach, most);
                let h = &mut self.heel[side];
                if at_once {
                    *h = need;
                } else if (need - *h).abs() > loco.heel_band {
                    let want = need - loco.heel_band.copysign(need - *h) * 0.5;
                    let step = loco.heel_speed * dt;
                    *h += (want - *h).clamp(-step, step);
                }
                (ankle_targets[side], ankle_rots[side]) =
                    stance::turn_heel(p[hip], ankle_targets[side], ankle_rots[side], toe_t, *h);
            }
        } else {
            self.heel = [0.0; 2];
        }
        // lower the pelvis if a target is out of the leg's exact reach
        let mut drop = 0.0f32;
        for (side, leg) in LEGS.iter().enumerate() {
            let hip = leg[0].index();
            let reach = leg_reach(p, side, s.leg_ik.soft) - 1e-4;
            let v = p[hip] - ankle_targets[side];
            let horiz2 = v.x * v.x + v.z * v.z;
            if v.length() > reach {
                let need = if reach * reach > horiz2 {
                    v.y - (reach * reach - horiz2).sqrt()
                } else {
                    f32::INFINITY
                };
                drop = drop.max(need);
            }
        }
        // walking on the feet's swing, a stance foot the leg cannot reach is dragged rather
        // than the whole body lowered
        let most = if reach_walk {
            loco.walk_pelvis_drop.min(s.max_pelvis_drop)
        } else if stance_targets.is_some() && !gait && !glide {
            stand_drop
        } else {
            s.max_pelvis_drop
        };
        let drop = drop.clamp(0.0, most * scale);
        // …and dragged along the ground, not held up at the leg's full stretch towards it
        // (a foot hanging in the air behind the body)
        let mut dragged = [false; 2];
        if reach_walk && loco.walk_ground_drag {
            for (side, leg) in LEGS.iter().enumerate() {
                let hip = p[leg[0].index()] - Vec3::Y * drop;
                let reach = leg_reach(p, side, s.leg_ik.soft) - 1e-4;
                let to = stance::drag_into_reach(hip, ankle_targets[side], reach);
                dragged[side] = to.distance(ankle_targets[side]) > 0.01 * scale;
                ankle_targets[side] = to;
            }
        }
        if drop > 0.0 {
            pelvis.y -= drop;
            for x in p.iter_mut() {
                x.y -= drop;
            }
            *pelvis_drop = drop;
        }
        for (side, leg) in LEGS.iter().enumerate() {
            let [hip, knee, ankle, toe] = leg.map(|j| j.index());
            let chain = Chain {
                rotations: [g[hip], g[knee], g[ankle]],
                positions: [p[hip], p[knee], p[ankle]],
            };
            // the knee's forward direction keeps a straight leg's knee pointing forward
            let hint = p[knee] + g[knee] * Vec3::Z * (0.1 * scale);
            let out = solve_two_bone(
                &chain,
                &IkTarget {
                    position: ankle_targets[side],
                    rotation: Some(ankle_rots[side]),
                    hint: Some(hint),
                },
                &s.leg_ik,
            );
            [g[hip], g[knee], g[ankle]] = out.rotations;
            [p[hip], p[knee], p[ankle]] = out.positions;
            p[toe] = p[ankle] + g[ankle] * input.skeleton.offsets[toe];
            g[toe] = g[ankle] * input.local[toe];
        }
        // whatever the legs could not do (a target closer than the leg folds, a pelvis
        // below the ground): raise the body so no joint but the arms' is below the ground
        let mut raise = 0.0f32;
        for j in 0..NUM_JOINTS {
            if ARMS.iter().any(|a| a[1..].iter().any(|x| x.index() == j)) {
                continue;
            }
            let clearance = match j {
                10 | 11 => input.feet.toe,
                7 | 8 => input.feet.ankle,
                _ => 0.0,
            };
            raise = raise.max(ground.height(p[j].x, p[j].z) + clearance - p[j].y);
        }
        if raise > 0.0 && raise.is_finite() {
            pelvis.y += raise;
            for x in p.iter_mut() {
                x.y += raise;
            }
            *pelvis_drop -= raise;
        }
        for (side, leg) in LEGS.iter().enumerate() {
            self.last_feet[side] = Some((p[leg[3].index()], g[leg[2].index()]));
            // a foot the leg could not take to its planted place is dragged, not planted
            if (stance_targets.is_some() || reach_walk)
                && (dragged[side] || p[leg[2].index()].distance(ankle_targets[side]) > 0.01 * scale)
            {
                contact_out[side] = false;
            }
        }
        self.last_contact = *contact_out;
    }
}
