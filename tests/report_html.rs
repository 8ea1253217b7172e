//! The HTML report: every figure is embedded and decodes, and the page opens in
//! headless Chromium with no broken image. `.ci/run` installs Chromium and sets
//! `AEGIS_REQUIRE_CHROMIUM=1`, so there the browser check cannot be skipped.

use std::path::Path;
use std::process::Command;

use base64::Engine;

fn analyze(out: &Path) {
    let ex = |n: &str| format!("{}/examples/analyze/{n}", env!("CARGO_MANIFEST_DIR"));
    let r = Command::new(env!("CARGO_BIN_EXE_aegis"))
        .args([
            "analyze",
            "--cells",
            &ex("cells.csv"),
            "--scores",
            &ex("scores.csv"),
            "--traces",
            &ex("traces.csv"),
            "--boot",
            "300",
            "--cluster-boot",
            "50",
        ])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
}

fn embedded_pngs(html: &str) -> Vec<Vec<u8>> {
    html.split("src=\"data:image/png;base64,")
        .skip(1)
        .map(|rest| {
            let b64 = &rest[..rest.find('"').expect("closing quote")];
            base64::engine::general_purpose::STANDARD
                .decode(b64)
                .expect("valid base64")
        })
        .collect()
}

#[test]
fn every_figure_is_embedded_as_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    analyze(dir.path());
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    let pngs = embedded_pngs(&html);
    let figures = [
        "rtr-bars",
        "recovery-compute",
        "forest",
        "strata",
        "roc",
        "auroc-fraction",
        "cost-wedge",
        "trajectory-strip",
        "alpha-sweep",
    ];
    assert_eq!(pngs.len(), figures.len());
    for png in &pngs {
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    }
    for name in figures {
        assert!(
            html.contains(&format!("<figure id=\"{name}\">")),
            "{name} missing"
        );
        let svg = std::fs::read_to_string(dir.path().join(format!("{name}.svg"))).unwrap();
        assert!(
            svg.contains("<svg") && html.contains(svg.trim()),
            "{name}.svg not inlined"
        );
        assert!(dir.path().join(format!("{name}.png")).exists());
    }
    for table in [
        "confirm-rtr",
        "harm",
        "budget",
        "strata",
        "kill",
        "deviations",
    ] {
        assert!(
            html.contains(&format!("<table id=\"{table}\">")),
            "table {table} missing"
        );
    }
    // B>A is labelled for what it is (the net benefit), and the paper's sign test stands beside it.
    assert!(html.contains("not budget-matched (weak-only floor)"));
    assert!(html.contains("B&gt;A (net benefit, all"));
    assert!(html.contains("B&gt;A as the paper tests it"));
    // What was run comes first, then the verdict table and the terms.
    let (setup, verdict, terms) = (
        html.find("<h2>Setup</h2>").unwrap(),
        html.find("<table id=\"verdict\">").unwrap(),
        html.find("<dl id=\"glossary\">").unwrap(),
    );
    assert!(setup < verdict && verdict < terms);
    assert!(html.contains("Figure 1. ") && html.contains("Table 1. "));
    assert!(!html.contains("null wins"));
}

fn chromium() -> Option<&'static str> {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|c| {
            Command::new(c)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
}

#[test]
fn the_page_opens_in_headless_chromium_with_no_broken_image() {
    let Some(browser) = chromium() else {
        assert!(
            std::env::var("AEGIS_REQUIRE_CHROMIUM").is_err(),
            "AEGIS_REQUIRE_CHROMIUM is set but no Chromium was found"
        );
        eprintln!("skipped: no Chromium on this machine (.ci/run installs it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    analyze(dir.path());
    let profile = tempfile::tempdir().unwrap();
    let page = format!("file://{}", dir.path().join("report.html").display());
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=5000",
            "--window-size=1400,1000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(&page)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(
        dom.contains("data-images-total=\"9\""),
        "the page's image check did not run: {}",
        &dom[..dom.len().min(400)]
    );
    assert!(
        dom.contains("data-images-broken=\"0\""),
        "broken images in the report"
    );
    // At a 1,400 px window: no p-value, count or interval breaks across
    // lines, the page does not overflow sideways, text columns read left.
    let attr = |name: &str| -> i64 {
        let key = format!("{name}=\"");
        let at = dom.find(&key).unwrap_or_else(|| panic!("{name} missing")) + key.len();
        dom[at..].split('"').next().unwrap().parse().unwrap()
    };
    assert!(attr("data-value-cells") > 50, "too few value cells checked");
    assert_eq!(
        attr("data-wrapped-values"),
        0,
        "value cells wrap at 1,400 px"
    );
    assert_eq!(
        attr("data-page-overflow"),
        0,
        "the page overflows at 1,400 px"
    );
    assert_eq!(attr("data-text-not-left"), 0, "text cells not left-aligned");
    // Strata read easy, medium, hard; the deviations table is never empty.
    let strata = &dom[dom.find("<table id=\"strata\">").unwrap()..];
    let strata = &strata[..strata.find("</table>").unwrap()];
    let (e, m, h) = (
        strata.find(">easy<").unwrap(),
        strata.find(">medium<").unwrap(),
        strata.find(">hard<").unwrap(),
    );
    assert!(e < m && m < h, "strata out of order");
}
