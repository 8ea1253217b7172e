//! The task suite: LIBERO-Spatial's instructions, and layouts in which the
//! relation, not a position, picks out the target bowl.

use aegis_world::suite::{Kind, Layout, Suite, TABLE_HALF};
use aegis_world::WorldError;

const SEEDS: u64 = 300;

#[test]
fn the_ten_instructions_are_libero_spatials() {
    let suite = Suite::libero_spatial();
    let phrases = [
        "between the plate and the ramekin",
        "next to the ramekin",
        "from table center",
        "on the cookie box",
        "in the top drawer of the wooden cabinet",
        "on the ramekin",
        "next to the cookie box",
        "on the stove",
        "next to the plate",
        "on the wooden cabinet",
    ];
    for (task, phrase) in suite.tasks().iter().zip(phrases) {
        assert_eq!(
            task.instruction,
            format!("pick up the black bowl {phrase} and place it on the plate")
        );
        assert_eq!(task.horizon, 280);
    }
}

#[test]
fn layouts_are_keyed_by_task_and_seed() {
    let suite = Suite::libero_spatial();
    assert_eq!(suite.layout(4, 7).unwrap(), suite.layout(4, 7).unwrap());
    assert_ne!(suite.layout(4, 7).unwrap(), suite.layout(4, 8).unwrap());
    assert_ne!(
        suite.layout(4, 7).unwrap().objects[2].pose,
        suite.layout(5, 7).unwrap().objects[2].pose
    );
}

fn check(layout: &Layout, suite: &Suite) {
    let relation = suite.tasks()[layout.task].relation;
    let ctx = format!("task {} seed {}", layout.task, layout.seed);
    assert!(
        layout.satisfies(relation, &layout.target().pose),
        "{ctx}: target does not satisfy {relation:?}"
    );
    assert!(
        !layout.satisfies(relation, &layout.other_bowl().pose),
        "{ctx}: the other bowl also satisfies {relation:?}"
    );
    let on_table: Vec<_> = layout.objects.iter().filter(|o| o.pose.z == 0.0).collect();
    for (i, a) in on_table.iter().enumerate() {
        assert!(
            a.pose.x.abs() + a.radius <= TABLE_HALF[0] + 1e-12,
            "{ctx}: {:?} off the table",
            a.kind
        );
        assert!(
            a.pose.y.abs() + a.radius <= TABLE_HALF[1] + 1e-12,
            "{ctx}: {:?} off the table",
            a.kind
        );
        for b in &on_table[i + 1..] {
            let d = (a.pose.x - b.pose.x).hypot(a.pose.y - b.pose.y);
            assert!(
                d >= a.radius + b.radius,
                "{ctx}: {:?} overlaps {:?}",
                a.kind,
                b.kind
            );
        }
    }
    assert_eq!(
        layout
            .objects
            .iter()
            .filter(|o| o.kind == Kind::TargetBowl)
            .count(),
        1
    );
    assert_eq!(
        layout
            .objects
            .iter()
            .filter(|o| o.kind == Kind::OtherBowl)
            .count(),
        1
    );
}

#[test]
fn every_layout_places_the_target_by_its_relation_and_nothing_overlaps() {
    let suite = Suite::libero_spatial();
    for task in 0..suite.tasks().len() {
        for seed in 0..SEEDS {
            let layout = suite.layout(task, seed).unwrap_or_else(|e| panic!("{e}"));
            check(&layout, &suite);
        }
    }
}

#[test]
fn positions_vary_so_the_relation_not_a_place_identifies_the_target() {
    let suite = Suite::libero_spatial();
    for task in 0..suite.tasks().len() {
        let xs: Vec<f64> = (0..50)
            .map(|seed| suite.layout(task, seed).unwrap().target().pose.x)
            .collect();
        let (lo, hi) = xs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(*x), b.max(*x))
            });
        let spread = if task == 2 { 0.02 } else { 0.2 };
        assert!(
            hi - lo > spread,
            "task {task}: target x only spans {lo:.3}..{hi:.3}"
        );
    }
}

#[test]
fn an_unknown_task_lists_the_valid_ones() {
    let err = Suite::libero_spatial().layout(10, 0).unwrap_err();
    assert!(matches!(
        err,
        WorldError::UnknownTask {
            task: 10,
            last: 9,
            ..
        }
    ));
    let text = err.to_string();
    assert!(
        text.contains("valid tasks are 0..=9") && text.contains("3: spatial_03_on_cookie_box"),
        "{text}"
    );
}
