//! What the plugin did and what it cost: the read-only [`SageStats`] resource and the same
//! numbers as Bevy [`Diagnostic`]s (`sage/…`, shown by `LogDiagnosticsPlugin` or any
//! diagnostics overlay).

use bevy::diagnostic::{Diagnostic, DiagnosticPath, Diagnostics, RegisterDiagnostic};
use bevy::prelude::*;

/// The plugin's work counters, updated at the end of [`crate::SageSystems::Apply`] every
/// frame. Read-only: the plugin writes it, games and benchmarks read it
/// (`Res<SageStats>`). In async mode (see [`crate::SageSettings::async_inference`]) a frame's
/// model time is counted in the frame its results are applied.
#[derive(Resource, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Resource, Debug, Default, Clone)]
pub struct SageStats {
    frame_steps: usize,
    frame_model_seconds: f64,
    frame_plugin_seconds: f64,
    frame_solve_seconds: f64,
    total_steps: u64,
    total_model_seconds: f64,
    total_plugin_seconds: f64,
    total_solve_seconds: f64,
}

impl SageStats {
    /// Model steps run this frame, all avatars together (0 on some frames above the model's
    /// rate, several after a hitch).
    pub const STEPS: DiagnosticPath = DiagnosticPath::const_new("sage/steps");
    /// Milliseconds in the model stages (upper, lower, decode, refine) this frame.
    pub const MODEL_MS: DiagnosticPath = DiagnosticPath::const_new("sage/model_ms");
    /// Milliseconds of the model stages per model step, on frames that ran any.
    pub const MODEL_MS_PER_STEP: DiagnosticPath =
        DiagnosticPath::const_new("sage/model_ms_per_step");
    /// Milliseconds in the plugin's own work (gather, solve, apply) this frame.
    pub const PLUGIN_MS: DiagnosticPath = DiagnosticPath::const_new("sage/plugin_ms");
    /// Milliseconds of that in the solve stage this frame.
    pub const SOLVE_MS: DiagnosticPath = DiagnosticPath::const_new("sage/solve_ms");

    /// Model steps run this frame (all avatars).
    pub fn frame_steps(&self) -> usize {
        self.frame_steps
    }
    /// Seconds in the model stages this frame.
    pub fn frame_model_seconds(&self) -> f64 {
        self.frame_model_seconds
    }
    /// Seconds in gather + solve + apply this frame.
    pub fn frame_plugin_seconds(&self) -> f64 {
        self.frame_plugin_seconds
    }
    /// Seconds of that in the solve stage this frame.
    pub fn frame_solve_seconds(&self) -> f64 {
        self.frame_solve_seconds
    }
    /// Model steps since the app started.
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }
    /// Seconds in the model stages since the app started.
    pub fn total_model_seconds(&self) -> f64 {
        self.total_model_seconds
    }
    /// Seconds in gather + solve + apply since the app started.
    pub fn total_plugin_seconds(&self) -> f64 {
        self.total_plugin_seconds
    }
    /// Seconds in the solve stage since the app started.
    pub fn total_solve_seconds(&self) -> f64 {
        self.total_solve_seconds
    }
    /// Mean milliseconds of the model stages per step since the app started (0 before the
    /// first step).
    pub fn model_ms_per_step(&self) -> f64 {
        1e3 * self.total_model_seconds / self.total_steps.max(1) as f64
    }
}

/// Registers the diagnostics (a `DiagnosticsStore` is created if the app has none).
pub(crate) fn register(app: &mut App) {
    app.init_resource::<SageStats>();
    for (path, suffix) in [
        (SageStats::STEPS, ""),
        (SageStats::MODEL_MS, " ms"),
        (SageStats::MODEL_MS_PER_STEP, " ms"),
        (SageStats::PLUGIN_MS, " ms"),
        (SageStats::SOLVE_MS, " ms"),
    ] {
        app.register_diagnostic(Diagnostic::new(path).with_suffix(suffix));
    }
}

/// Copies the frame's counters out of the step batch into [`SageStats`] and the diagnostics.
pub(crate) fn publish(
    batch: Res<crate::systems::StepBatch>,
    mut stats: ResMut<SageStats>,
    mut diagnostics: Diagnostics,
) {
    let c = batch.counters();
    *stats = SageStats {
        frame_steps: c.steps,
        frame_model_seconds: c.model_seconds,
        frame_plugin_seconds: c.plugin_seconds,
        frame_solve_seconds: c.solve_seconds,
        total_steps: c.total_steps,
        total_model_seconds: c.total_model_seconds,
        total_plugin_seconds: c.total_plugin_seconds,
        total_solve_seconds: c.total_solve_seconds,
    };
    diagnostics.add_measurement(&SageStats::STEPS, || c.steps as f64);
    diagnostics.add_measurement(&SageStats::MODEL_MS, || 1e3 * c.model_seconds);
    if c.steps > 0 {
        diagnostics.add_measurement(&SageStats::MODEL_MS_PER_STEP, || {
            1e3 * c.model_seconds / c.steps as f64
        });
    }
    diagnostics.add_measurement(&SageStats::PLUGIN_MS, || 1e3 * c.plugin_seconds);
    diagnostics.add_measurement(&SageStats::SOLVE_MS, || 1e3 * c.solve_seconds);
}
