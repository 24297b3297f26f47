//! Shared by the headless test files added with characters, origin moves and faults: the
//! assets folder and an app with the shipped weights on manual time steps.

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

/// A path in the repository's `assets/`.
pub fn asset(p: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets")
        .join(p)
}

/// The SAGE weight file `assets/models/<file>`, loaded into `cell` once per test binary.
fn shipped(
    cell: &'static OnceLock<Arc<sage_model::Engine>>,
    file: &str,
) -> Arc<sage_model::Engine> {
    cell.get_or_init(|| {
        let path = asset(&format!("models/{file}"));
        Arc::new(sage_model::Engine::Sage(
            sage_model::io::load_engine(path).unwrap(),
        ))
    })
    .clone()
}

/// The shipped weights, loaded once per test binary.
pub fn engine() -> Arc<sage_model::Engine> {
    static E: OnceLock<Arc<sage_model::Engine>> = OnceLock::new();
    shipped(&E, "sage-cpu64-v1.safetensors")
}

/// The shipped `tiny` weights (for far avatars), loaded once per test binary.
#[allow(dead_code)] // not every test binary uses it
pub fn tiny_engine() -> Arc<sage_model::Engine> {
    static E: OnceLock<Arc<sage_model::Engine>> = OnceLock::new();
    shipped(&E, "sage-tiny-v1.safetensors")
}

/// MinimalPlugins + TransformPlugin + the plugin on the shipped weights, `hz` frames per second.
#[allow(dead_code)] // not every test binary uses it
pub fn app(hz: f64) -> App {
    app_with(hz, |p| p)
}

/// [`app`] with the plugin changed by `f` (its model source is the shipped weights).
#[allow(dead_code)] // not every test binary uses it
pub fn app_with(
    hz: f64,
    f: impl FnOnce(sage_avatar::plugin::SagePlugin) -> sage_avatar::plugin::SagePlugin,
) -> App {
    app_on(hz, engine(), f)
}

/// [`app_with`] on the weights of `model`.
#[allow(dead_code)] // not every test binary uses it
pub fn app_on(
    hz: f64,
    model: Arc<sage_model::Engine>,
    f: impl FnOnce(sage_avatar::plugin::SagePlugin) -> sage_avatar::plugin::SagePlugin,
) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        TransformPlugin,
        sage_avatar::plugin::SagePlugins.set(f(sage_avatar::plugin::SagePlugin::default()
            .with_model_source(sage_avatar::plugin::ModelSource::Loaded(model)))),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / hz,
    )));
    app.finish();
    app.cleanup();
    app
}

/// Writes a regression-baseline weight file with seeded weights into `dir` (what `sage train
/// baseline` writes, untrained) and returns its path.
#[allow(dead_code)] // not every test binary uses it
pub fn seeded_baseline(dir: &std::path::Path) -> std::path::PathBuf {
    let cfg = sage_model::baseline::RegressionConfig::preset("regression-64").unwrap();
    let (_, vm) =
        sage_model::baseline::Regressor::random(&cfg, 4, &candle_core::Device::Cpu).unwrap();
    let path = dir.join("baseline.safetensors");
    sage_model::io::save_regression(&path, &cfg, &sage_model::io::varmap_tensors(&vm)).unwrap();
    path
}

/// A writer that takes `left` more bytes, then fails every write (a disk filling up); what it
/// took is in `written`.
#[derive(Clone)]
#[allow(dead_code)] // not every test binary uses it
pub struct FailAfter {
    /// The bytes taken.
    pub written: Arc<std::sync::Mutex<Vec<u8>>>,
    /// Bytes still taken before the writes fail.
    pub left: usize,
}

impl std::io::Write for FailAfter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "no space left",
            ));
        }
        let n = b.len().min(self.left);
        self.written.lock().unwrap().extend_from_slice(&b[..n]);
        self.left -= n;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Spawns an avatar (the model's size) fed by a looping player of `assets/recordings/<clip>`.
#[allow(dead_code)] // not every test binary uses it
pub fn spawn_played_avatar(app: &mut App, clip: &str) -> Entity {
    use bevy::ecs::system::RunSystemOnce;
    use sage_avatar::plugin::{HeadHeight, SageAvatar, SpawnSageAvatar};
    let path = asset(&format!("recordings/{clip}.sagerec"));
    let rec = Arc::new(sage_motion::recording::Recording::from_path(path).unwrap());
    app.world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(SageAvatar::default().with_head_height(HeadHeight::Model))
                .root;
            sage_avatar::plugin::spawn_playback_trackers(&mut commands, a, rec.clone());
            a
        })
        .unwrap()
}

/// Pose `k` (0 head, 1 left wrist, 2 right wrist) of a recording at `t` seconds: linear and
/// spherical interpolation between its frames, held at the ends.
#[allow(dead_code)] // not every test binary uses it
pub fn recording_pose(rec: &sage_motion::recording::Recording, k: usize, t: f64) -> (Vec3, Quat) {
    let fr = &rec.frames;
    let i = fr.partition_point(|x| x.time <= t).clamp(1, fr.len() - 1);
    let (a, b) = (&fr[i - 1], &fr[i]);
    let u = ((t - a.time) / (b.time - a.time)).clamp(0.0, 1.0) as f32;
    (
        a.poses[k].position.lerp(b.poses[k].position, u),
        a.poses[k].rotation.slerp(b.poses[k].rotation, u),
    )
}

/// A tracker driven by its transform (not by timestamped samples), moved along pose `k` of a
/// recording at the plugin's clock, `Time<Real>` (as a game or XR runtime would; a long frame is
/// that much of the player's motion, where `Time<Virtual>` would clamp it to 0.25 s).
#[allow(dead_code)] // not every test binary uses it
#[derive(Component)]
pub struct Follow {
    /// The recording.
    pub rec: Arc<sage_motion::recording::Recording>,
    /// Its pose: 0 head, 1 left wrist, 2 right wrist.
    pub k: usize,
}

/// Moves every [`Follow`] tracker to its recording's pose now.
#[allow(dead_code)] // not every test binary uses it
pub fn follow(time: Res<Time<Real>>, mut q: Query<(&Follow, &mut Transform)>) {
    let t = time.elapsed_secs_f64();
    for (f, mut tf) in &mut q {
        (tf.translation, tf.rotation) = recording_pose(&f.rec, f.k, t);
    }
}

/// An avatar with `settings` and its three trackers following `rec` ([`follow`] added before
/// the plugin's gathering).
#[allow(dead_code)] // not every test binary uses it
pub fn spawn_followed(
    app: &mut App,
    rec: Arc<sage_motion::recording::Recording>,
    settings: sage_avatar::plugin::SageAvatar,
) -> (Entity, [Entity; 3]) {
    use bevy::ecs::system::RunSystemOnce;
    use sage_avatar::plugin::{SageSystems, SpawnSageAvatar, Tracker, TrackerRole};
    app.add_systems(Update, follow.before(SageSystems::Gather));
    app.world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands.spawn_sage_avatar(settings.clone()).root;
            let t = TrackerRole::ALL.map(|role| {
                commands
                    .spawn((
                        Transform::default(),
                        Tracker::new(role, a),
                        Follow {
                            rec: rec.clone(),
                            k: role.index(),
                        },
                    ))
                    .id()
            });
            (a, t)
        })
        .unwrap()
}
