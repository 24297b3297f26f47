//! The `Solve` stage: each new pose placed on its avatar's scaled rig, then the solve stage.

#[allow(unused_imports)]
use super::*;

/// Stage 6: place every new pose on its avatar's scaled rig (the estimated head meets the tracked
/// head) and run the solve stage on it.
pub(crate) fn solve(
    settings: Res<SageSettings>,
    mut batch: ResMut<StepBatch>,
    mut avatars: Query<(&SageAvatar, &mut AvatarRuntime, Option<&SolveGround>)>,
) {
    let start = Instant::now();
    let b = &mut *batch;
    b.poses.clear();
    for (i, job) in b.jobs.iter().enumerate() {
        let Ok((a, mut rt, ground)) = avatars.get_mut(job.avatar) else {
            b.poses.push(None);
            continue;
        };
        if b.refined.len() < (i + 1) * POSE_DIM || b.unrefined.len() < (i + 1) * POSE_DIM {
            b.poses.push(None);
            continue;
        }
        let est = pose_from_output(
            &b.refined[i * POSE_DIM..(i + 1) * POSE_DIM],
            &b.unrefined[i * POSE_DIM..(i + 1) * POSE_DIM],
            job.yaw,
        );
        let mut local = est.local_rotations;
        local[0] = model_to_bevy_rot(local[0]);
        // after a switch of the avatar's model: the old model's pose eases into the new one's
        rt.blend.apply(&mut local, job.time, a.model_blend);
        if a.missing_joints.iter().any(|m| *m) {
            sage_character::share_missing(&a.missing_joints, &mut local);
        }
        let scale = avatar_scale(a, &rt);
        // the estimated head meets the tracked head
        let (global, rel) = pose_fk(a, scale, &local, Vec3::ZERO);
        let at_head = job.head - rel[Joint::Head.index()];
        let raw_pelvis = keep_above_floor(a, scale, &rel, at_head);
        let raw_positions = rel.map(|p| p + raw_pelvis);
        let s = &a.solve;
        let on = s.hands || s.feet || s.head_rotation || s.filter.is_some();
        let pose = if on {
            let rig = a.rig.scaled(scale);
            let dt = rt
                .last_solve
                .map_or(1.0 / settings.rate as f32, |t| (job.time - t) as f32);
            rt.last_solve = Some(job.time);
            let target = |k: usize, weight: f32| JointTarget {
                position: job.trackers[k].0,
                rotation: job.trackers[k].1,
                weight,
            };
            let input = SolveInput {
                skeleton: &rig,
                scale: scale * a.rig_head_height() / model_head_height(),
                local,
                pelvis: if s.feet { at_head } else { raw_pelvis },
                head: Some(target(0, 1.0)),
                wrists: [target(1, job.hand_weight[0]), target(2, job.hand_weight[1])].map(Some),
                feet: FootClearance {
                    toe: a.feet.toe * scale,
                    ankle: a.feet.ankle * scale,
                },
                dt,
            };
            let flat = sage_body::ground::FlatGround {
                height: a.floor_height,
            };
            let g: &dyn sage_body::ground::Ground = match ground {
                Some(g) => g,
                None => &flat,
            };
            let out = rt.solver.solve(&input, g, s);
            StepPose {
                est,
                local: out.local,
                global: out.global,
                positions: out.positions,
                pelvis: out.pelvis,
                raw_local: local,
                raw_positions,
                contact: out.contact,
                pelvis_drop: out.pelvis_drop,
                locomotion: out.locomotion,
            }
        } else {
            StepPose {
                est,
                local,
                global,
                positions: raw_positions,
                pelvis: raw_pelvis,
                raw_local: local,
                raw_positions,
                contact: [false; 2],
                pelvis_drop: 0.0,
                locomotion: sage_solve::Locomotion::Walking,
            }
        };
        b.poses.push(Some(pose));
    }
    batch.solve_time(start.elapsed().as_secs_f64());
    batch.plugin_time(start);
}
