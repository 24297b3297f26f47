//! Reflection and serde of the plugin's public types: every component, resource and message is
//! registered; an inspector-style edit through reflection reaches the solve stage (the remote
//! wrappers of the Bevy-free settings types write the real fields); the avatar settings survive
//! serde and reflection serialisation round trips.

mod common;

use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use bevy::reflect::serde::{TypedReflectDeserializer, TypedReflectSerializer};
use bevy::reflect::{FromReflect, GetPath, PartialReflect, ReflectRef};
use sage_avatar::plugin::*;
use sage_body::filter::OneEuroParams;
use sage_motion::recording::Recording;
use serde::de::DeserializeSeed;
use std::any::TypeId;
use std::sync::Arc;

#[test]
fn every_public_type_is_registered_for_reflection() {
    let app = common::app(60.0);
    let registry = app.world().resource::<AppTypeRegistry>().read();
    let components: [(TypeId, &str); 12] = [
        (TypeId::of::<SageAvatar>(), "SageAvatar"),
        (TypeId::of::<BodyPose>(), "BodyPose"),
        (TypeId::of::<AvatarJoint>(), "AvatarJoint"),
        (TypeId::of::<AvatarRuntime>(), "AvatarRuntime"),
        (TypeId::of::<AvatarSkeleton>(), "AvatarSkeleton"),
        (TypeId::of::<SolveGround>(), "SolveGround"),
        (TypeId::of::<Tracker>(), "Tracker"),
        (TypeId::of::<TrackerSamples>(), "TrackerSamples"),
        (TypeId::of::<TrackerRecorder>(), "TrackerRecorder"),
        (TypeId::of::<RecordingPlayer>(), "RecordingPlayer"),
        (TypeId::of::<character::SageCharacter>(), "SageCharacter"),
        (
            TypeId::of::<character::SageFirstPerson>(),
            "SageFirstPerson",
        ),
    ];
    let registered = |id: TypeId, name: &str| {
        registry
            .get(id)
            .unwrap_or_else(|| panic!("{name} is not registered"))
    };
    for (id, name) in components {
        let r = registered(id, name);
        assert!(
            r.data::<ReflectComponent>().is_some(),
            "{name}: no ReflectComponent"
        );
    }
    let resources: [(TypeId, &str); 3] = [
        (TypeId::of::<SageModel>(), "SageModel"),
        (TypeId::of::<SageSettings>(), "SageSettings"),
        (TypeId::of::<SageStats>(), "SageStats"),
    ];
    for (id, name) in resources {
        let r = registered(id, name);
        assert!(
            r.data::<ReflectResource>().is_some(),
            "{name}: no ReflectResource"
        );
    }
    let others: [(TypeId, &str); 19] = [
        (TypeId::of::<PoseEstimated>(), "PoseEstimated"),
        (TypeId::of::<TrackingLost>(), "TrackingLost"),
        (TypeId::of::<TrackingRestored>(), "TrackingRestored"),
        (TypeId::of::<TrackingOriginMoved>(), "TrackingOriginMoved"),
        (TypeId::of::<TeleportDetected>(), "TeleportDetected"),
        (TypeId::of::<CalibrationDone>(), "CalibrationDone"),
        (TypeId::of::<Recalibrate>(), "Recalibrate"),
        (TypeId::of::<ModelLoadFailed>(), "ModelLoadFailed"),
        (TypeId::of::<StartRecording>(), "StartRecording"),
        (TypeId::of::<StopRecording>(), "StopRecording"),
        (TypeId::of::<RecordingSaved>(), "RecordingSaved"),
        (TypeId::of::<HeadHeight>(), "HeadHeight"),
        (TypeId::of::<HandLoss>(), "HandLoss"),
        (TypeId::of::<PoseSource>(), "PoseSource"),
        (TypeId::of::<TrackingStatus>(), "TrackingStatus"),
        (TypeId::of::<TrackerRole>(), "TrackerRole"),
        (TypeId::of::<TrackerOffset>(), "TrackerOffset"),
        (TypeId::of::<TrackerSource>(), "TrackerSource"),
        (TypeId::of::<SageClock>(), "SageClock"),
    ];
    for (id, name) in others {
        registered(id, name);
    }
    // the remote wrappers the settings' fields go through
    for (id, name) in [
        (
            TypeId::of::<reflect::SolveSettingsReflect>(),
            "SolveSettingsReflect",
        ),
        (TypeId::of::<reflect::SkeletonReflect>(), "SkeletonReflect"),
        (TypeId::of::<reflect::JointReflect>(), "JointReflect"),
        (TypeId::of::<reflect::PoseKindReflect>(), "PoseKindReflect"),
    ] {
        registered(id, name);
    }
}

/// Reads the avatar's `SageAvatar` through the registry, as an inspector does.
fn reflected<T>(app: &mut App, avatar: Entity, f: impl FnOnce(&dyn Reflect) -> T) -> T {
    let registry = app.world().resource::<AppTypeRegistry>().clone();
    let registry = registry.read();
    let rc = registry
        .get_type_data::<ReflectComponent>(TypeId::of::<SageAvatar>())
        .unwrap();
    f(rc.reflect(app.world().entity(avatar)).unwrap())
}

#[test]
fn an_inspector_edit_of_the_solve_settings_reaches_the_solve_stage() {
    let rec = Recording::from_path(common::asset("recordings/12_01.sagerec")).unwrap();
    let rec = Arc::new(rec);
    let mut app = common::app(60.0);
    let avatar = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let settings = SageAvatar::default()
                .with_head_height(HeadHeight::Model)
                .with_interpolation(false);
            let a = commands.spawn_sage_avatar(settings).root;
            spawn_playback_trackers(&mut commands, a, rec.clone());
            a
        })
        .unwrap();

    // reads of the remote-reflected fields see the real values
    let (on_height, ground, filter_variant, pelvis) = reflected(&mut app, avatar, |r| {
        let filter = match r.reflect_path("solve.filter").unwrap().reflect_ref() {
            ReflectRef::Enum(e) => e.variant_name().to_string(),
            _ => panic!("solve.filter is not reflected as an enum"),
        };
        (
            *r.path::<f32>("solve.contact.on_height").unwrap(),
            *r.path::<bool>("solve.ground_feet").unwrap(),
            filter,
            *r.path::<Vec3>("rig.offsets[1]").unwrap(),
        )
    });
    assert_eq!(on_height, SolveSettings::game().contact.on_height);
    assert!(ground);
    assert_eq!(filter_variant, "None");
    assert_eq!(
        pelvis,
        sage_avatar::plugin::mannequin::mannequin_skeleton().offsets[1]
    );

    // with the solve on, the arms differ from the model's (the wrists go to the trackers)
    let arms = [
        Joint::LeftShoulder,
        Joint::RightShoulder,
        Joint::LeftElbow,
        Joint::RightElbow,
    ];
    let arm_change = |b: &BodyPose| {
        arms.iter()
            .map(|j| {
                let (q, r) = (
                    b.local_rotations[j.index()],
                    b.raw_local_rotations[j.index()],
                );
                1.0 - q.dot(r).abs()
            })
            .fold(0.0f32, f32::max)
    };
    let mut before = 0.0f32;
    let mut last = None;
    for _ in 0..90 {
        app.update();
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        if b.source == PoseSource::Estimated && last != Some(b.tick) {
            last = Some(b.tick);
            before = before.max(arm_change(b));
        }
    }
    assert!(before > 1e-4, "the solve did not move the arms: {before}");

    // turn the solve off through reflection, field by field, as an inspector would
    {
        let registry = app.world().resource::<AppTypeRegistry>().clone();
        let registry = registry.read();
        let rc = registry
            .get_type_data::<ReflectComponent>(TypeId::of::<SageAvatar>())
            .unwrap();
        let mut entity = app.world_mut().entity_mut(avatar);
        let mut r = rc.reflect_mut(&mut entity).unwrap();
        for field in [
            "solve.hands",
            "solve.head_rotation",
            "solve.feet",
            "solve.ground_feet",
        ] {
            *r.path_mut::<bool>(field).unwrap() = false;
        }
    }
    assert_eq!(
        app.world().get::<SageAvatar>(avatar).unwrap().solve,
        SolveSettings::off(),
        "the reflected edit did not reach the component"
    );
    let mut after = Vec::new();
    for _ in 0..30 {
        app.update();
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        if b.source == PoseSource::Estimated && last != Some(b.tick) {
            last = Some(b.tick);
            after.push(b.clone());
        }
    }
    assert!(after.len() > 20, "{} steps", after.len());
    for b in &after {
        for j in 0..sage_body::NUM_JOINTS {
            let d = 1.0 - b.local_rotations[j].dot(b.raw_local_rotations[j]).abs();
            assert!(
                d < 1e-6,
                "tick {}: joint {j} solved although the solve is off",
                b.tick
            );
        }
    }
}

fn custom_avatar() -> SageAvatar {
    let mut a = SageAvatar::default()
        .with_seed(7)
        .with_head_height(HeadHeight::Given(1.62));
    a.solve.hand_weight = 0.5;
    a.solve.contact.on_height = 0.021;
    a.solve.filter = Some(OneEuroParams {
        min_cutoff: 1.5,
        beta: 0.3,
        d_cutoff: 1.0,
    });
    a.hand_loss.relax_for = 0.9;
    a.missing_joints[sage_body::Joint::Spine3.index()] = true;
    a.rig.offsets[4].y -= 0.01;
    a
}

fn json(a: &SageAvatar) -> serde_json::Value {
    serde_json::to_value(a).unwrap()
}

#[test]
fn avatar_settings_round_trip_through_serde_and_a_partial_file_keeps_the_defaults() {
    let a = custom_avatar();
    let text = serde_json::to_string_pretty(&a).unwrap();
    let b: SageAvatar = serde_json::from_str(&text).unwrap();
    assert_eq!(json(&b), json(&a));
    assert_eq!(b.solve, a.solve);
    assert_eq!(b.rig, a.rig);
    assert_eq!(b.head_height, HeadHeight::Given(1.62));

    // a settings file names only what it changes
    let c: SageAvatar =
        serde_json::from_str(r#"{ "seed": 3, "head_height": { "Given": 1.7 } }"#).unwrap();
    let mut want = SageAvatar::default()
        .with_seed(3)
        .with_head_height(HeadHeight::Given(1.7));
    assert_eq!(json(&c), json(&want));
    assert_eq!(c.solve, SolveSettings::game());
    want.lost_after = 0.4;
    assert_ne!(json(&c), json(&want), "the comparison can fail");

    // tracker offsets (a per-user calibration)
    let off = TrackerOffset::openxr_grip(TrackerRole::LeftHand);
    let back: TrackerOffset = serde_json::from_str(&serde_json::to_string(&off).unwrap()).unwrap();
    assert_eq!(back, off);
}

#[test]
fn avatar_settings_round_trip_through_reflection_serialisation() {
    // what scenes and `bevy_remote` do: serialise through the type registry
    let app = common::app(60.0);
    let registry = app.world().resource::<AppTypeRegistry>().read();
    let a = custom_avatar();
    let ser = TypedReflectSerializer::new(&a as &dyn PartialReflect, &registry);
    let text = serde_json::to_string(&ser).unwrap();
    assert!(text.contains("\"on_height\":0.021"), "{text}");
    let de = TypedReflectDeserializer::of::<SageAvatar>(&registry);
    let value = de
        .deserialize(&mut serde_json::Deserializer::from_str(&text))
        .unwrap();
    let b = SageAvatar::from_reflect(&*value).expect("from_reflect");
    assert_eq!(json(&b), json(&a));
    assert_eq!(b.solve, a.solve);
}
