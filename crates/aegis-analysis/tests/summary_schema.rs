//! The published JSON Schema of summary.json (docs/summary.schema.json) is the
//! one generated from the typed `Summary`, and a real summary round-trips
//! through the type unchanged.
//!
//! After a deliberate change to the types, regenerate the file with
//! `AEGIS_UPDATE_SCHEMA=1 cargo test -p aegis-analysis --test summary_schema`
//! (and bump `SCHEMA_VERSION` if the change breaks readers).

use aegis_analysis::{Summary, SCHEMA_VERSION};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

#[test]
fn the_published_schema_is_the_one_the_types_generate() {
    let path = format!("{ROOT}/docs/summary.schema.json");
    let generated = serde_json::to_string_pretty(&Summary::json_schema()).unwrap() + "\n";
    if std::env::var_os("AEGIS_UPDATE_SCHEMA").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let published = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        published == generated,
        "docs/summary.schema.json is stale; regenerate it with \
         AEGIS_UPDATE_SCHEMA=1 cargo test -p aegis-analysis --test summary_schema"
    );
    let v: serde_json::Value = serde_json::from_str(&published).unwrap();
    assert_eq!(v["title"], "Summary");
    assert!(v["required"]
        .as_array()
        .unwrap()
        .iter()
        .any(|k| k == "schema_version"));
}

#[test]
fn the_demo_summary_round_trips_through_the_type() {
    let text = std::fs::read_to_string(format!(
        "{ROOT}/crates/aegis-report/tests/fixtures/demo-summary.json"
    ))
    .unwrap();
    let typed = Summary::from_json_str(&text).unwrap();
    assert_eq!(typed.schema_version, SCHEMA_VERSION);
    let original: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(serde_json::to_value(&typed).unwrap(), original);
}

#[test]
fn a_summary_of_another_version_or_none_is_refused_by_name() {
    let err = Summary::from_json_str(r#"{"schema_version": 99}"#)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("99") && err.contains(&SCHEMA_VERSION.to_string()),
        "{err}"
    );
    let err = Summary::from_json_str(r#"{"primary": []}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no schema_version"), "{err}");
}
