//! The `Apply` stage: `BodyPose`, interpolation between model steps, the display pass, joint transforms.

#[allow(unused_imports)]
use super::*;

/// Stage 7: update [`BodyPose`], then write every avatar's joints for this frame's time.
#[allow(clippy::type_complexity)]
pub(crate) fn apply(
    time: crate::SageTime,
    settings: Res<SageSettings>,
    mut batch: ResMut<StepBatch>,
    mut avatars: Query<(
        Entity,
        &SageAvatar,
        &mut AvatarRuntime,
        &mut BodyPose,
        Option<&GlobalTransform>,
    )>,
    mut joints: Query<(&AvatarJoint, &mut Transform)>,
    trackers: Query<(Entity, &Tracker, &TrackerSamples)>,
    mut estimated: MessageWriter<PoseEstimated>,
) {
    let start = Instant::now();
    let now = time.now();
    let dt = 1.0 / settings.rate;
    let roles = tracker_slots(trackers.iter().map(|(e, t, _)| (e, t)));
    let b = &*batch;
    for (job, pose) in b.jobs.iter().zip(&b.poses) {
        let Some(pose) = pose else { continue };
        let Ok((_, _, mut rt, mut body, _)) = avatars.get_mut(job.avatar) else {
            continue;
        };
        *body = BodyPose {
            tick: job.tick,
            time: job.time,
            source: PoseSource::Estimated,
            local_rotations: pose.local,
            global_rotations: pose.global,
            positions: pose.positions,
            raw_local_rotations: pose.raw_local,
            raw_positions: pose.raw_positions,
            foot_contact: pose.contact,
            pelvis_drop: pose.pelvis_drop,
            locomotion: pose.locomotion,
            estimate: Some(pose.est.clone()),
        };
        estimated.write(PoseEstimated {
            avatar: job.avatar,
            pose: body.clone(),
        });
        rt.history.push_back(TimedPose {
            time: job.time,
            pelvis: pose.pelvis,
            local: pose.local,
        });
        while rt.history.len() > 3 {
            rt.history.pop_front();
        }
        rt.steps += 1;
    }
    // the pose to show this frame, per avatar
    let mut shown: HashMap<Entity, (TimedPose, f32, Affine3A)> = HashMap::default();
    for (e, a, mut rt, mut body, g) in &mut avatars {
        let scale = avatar_scale(a, &rt);
        rt.display_wrists = [None; 2];
        let pose = match rt.status {
            TrackingStatus::Lost { since } => {
                let Some(held) = rt.held else { continue };
                let el = (now - since) as f32;
                if el <= a.hold_for {
                    body.source = PoseSource::Holding;
                    held
                } else {
                    let u = smoothstep((el - a.hold_for) / a.ease_for.max(1e-3));
                    let fwd = held.local[0] * Vec3::Z;
                    let yaw = Quat::from_rotation_y(fwd.x.atan2(fwd.z));
                    let n = neutral_pose(yaw);
                    let mut local = held.local;
                    for j in 0..NUM_JOINTS {
                        local[j] = held.local[j].slerp(n[j], u).normalize();
                    }
                    let stand = a.floor_height + rest_pelvis_height(a) * scale;
                    let mut pelvis = held.pelvis;
                    pelvis.y += (stand - pelvis.y) * u;
                    let (global, rel) = pose_fk(a, scale, &local, Vec3::ZERO);
                    let pelvis = keep_above_floor(a, scale, &rel, pelvis);
                    let positions = rel.map(|p| p + pelvis);
                    body.source = PoseSource::Neutral(u);
                    body.local_rotations = local;
                    body.global_rotations = global;
                    body.positions = positions;
                    TimedPose {
                        time: now,
                        pelvis,
                        local,
                    }
                }
            }
            _ => {
                let Some(last) = rt.history.back().copied() else {
                    continue;
                };
                let mut pose = if a.interpolate {
                    let delay = display_delay(&mut rt, now, dt * f64::from(a.model_every.max(1)));
                    interpolate(&rt.history, now - delay).unwrap_or(last)
                } else {
                    last
                };
                // the display pass: hands and head at the trackers' poses of this frame
                if a.interpolate
                    && (a.solve.hands || a.solve.head_rotation)
                    && rt.status == TrackingStatus::Tracking
                {
                    let slots = roles.get(&e).copied().unwrap_or_default();
                    // a tracker whose samples stopped is not followed (the model step's
                    // extrapolation is shown instead)
                    let at = |k: usize| {
                        let (_, tr, s) = trackers.get(slots[k]?).ok()?;
                        if s.latest()?.time < now - 2.0 * dt {
                            return None;
                        }
                        let (p, q) = s.sample_at(now)?;
                        Some(tr.offset.apply(p, q))
                    };
                    let weights = rt.hand_weights(now, &a.hand_loss);
                    let lost = rt.hands_lost();
                    let target = |k: usize, w: f32| {
                        at(k).map(|(position, rotation)| JointTarget {
                            position,
                            rotation,
                            weight: w,
                        })
                    };
                    let input = SolveInput {
                        skeleton: &a.rig.scaled(scale),
                        scale,
                        local: pose.local,
                        pelvis: pose.pelvis,
                        head: target(0, 1.0),
                        wrists: [0, 1].map(|k| {
                            if lost[k] {
                                None
                            } else {
                                target(k + 1, weights[k])
                            }
                        }),
                        feet: FootClearance {
                            toe: a.feet.toe * scale,
                            ankle: a.feet.ankle * scale,
                        },
                        dt: dt as f32,
                    };
                    let display = sage_solve::SolveSettings {
                        feet: false,
                        filter: None,
                        ..a.solve
                    };
                    let flat = sage_body::ground::FlatGround::default();
                    let out = sage_solve::Solver::new().solve(&input, &flat, &display);
                    rt.display_wrists = [0, 1].map(|k| {
                        if lost[k] || !a.solve.hands {
                            None
                        } else {
                            at(k + 1).map(|(p, _)| (p, weights[k] * a.solve.hand_weight))
                        }
                    });
                    pose.local = out.local;
                }
                pose
            }
        };
        rt.last_shown = Some(pose);
        let affine = g.map_or(Affine3A::IDENTITY, |g| g.affine());
        shown.insert(e, (pose, scale, affine));
    }
    for (j, mut tf) in &mut joints {
        let Some((pose, scale, affine)) = shown.get(&j.avatar) else {
            continue;
        };
        if j.joint == Joint::Pelvis {
            let inv = affine.inverse();
            let (_, parent_rot, _) = affine.to_scale_rotation_translation();
            tf.translation = inv.transform_point3(pose.pelvis);
            tf.rotation = (parent_rot.inverse() * pose.local[0]).normalize();
            tf.scale = Vec3::splat(*scale);
        } else {
            tf.rotation = pose.local[j.joint.index()];
        }
    }
    batch.plugin_time(start);
}

/// The display delay for this frame: `target` (one model step of the avatar's rate), reached
/// by steps of at most 10 % of the time since the last frame, so the shown time `now − delay`
/// keeps moving forward while the avatar's [`SageAvatar::model_every`] changes.
fn display_delay(rt: &mut AvatarRuntime, now: f64, target: f64) -> f64 {
    let delay = match rt.display_delay {
        Some((d, last)) => {
            let step = 0.1 * (now - last).max(0.0);
            d + (target - d).clamp(-step, step)
        }
        None => target,
    };
    rt.display_delay = Some((delay, now));
    delay
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shown time `now − delay` moves forward every frame, by 90–110 % of the frame time,
    /// while the target delay switches between one and two model steps (and back), at frame
    /// rates from 30 to 144 Hz.
    #[test]
    fn the_shown_time_keeps_moving_forward_while_the_delay_changes() {
        let dt = 1.0 / 60.0;
        for hz in [30.0, 60.0, 90.0, 144.0] {
            let mut rt = AvatarRuntime::default();
            let frame = 1.0 / hz;
            let mut last_shown: Option<f64> = None;
            for f in 0..400 {
                let now = f as f64 * frame;
                let target = if (100..250).contains(&f) {
                    2.0 * dt
                } else {
                    dt
                };
                let shown = now - display_delay(&mut rt, now, target);
                if let Some(prev) = last_shown {
                    let advance = (shown - prev) / frame;
                    assert!(
                        (0.9 - 1e-9..=1.1 + 1e-9).contains(&advance),
                        "{hz} Hz, frame {f}: {advance}"
                    );
                }
                last_shown = Some(shown);
            }
            // and it settles on the target
            let settled = rt.display_delay.unwrap().0;
            assert!((settled - dt).abs() < 1e-12, "{hz} Hz: {settled}");
        }
    }
}
