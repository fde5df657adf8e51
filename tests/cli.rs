//! The offline CLI end to end: files in, proto3 JSON out, exit codes and reasons for bad
//! input, a PNG report and PLY exports.

use std::path::{Path, PathBuf};
use std::process::Command;

use grindvis_io::write_file;
use grindvis_service::proto::DetectResponse;
use grindvis_synth::{builtin_part, generate, SceneParams};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grindvis"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grindvis-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scene_files(dir: &Path, seed: u64) -> (PathBuf, PathBuf, grindvis_synth::Scene) {
    let scene = generate(&builtin_part(), &SceneParams::with_seed(seed));
    let sample = dir.join("sample.ply");
    let scan = dir.join("scan.pcd");
    write_file(&sample, &scene.sample).unwrap();
    write_file(&scan, &scene.scan).unwrap();
    (sample, scan, scene)
}

#[test]
fn detect_writes_a_detect_response_that_parses_back() {
    let dir = tmp("ok");
    let (sample, scan, scene) = scene_files(&dir, 7);
    let out = dir.join("out.json");
    let report = dir.join("report.png");
    let export = dir.join("export");
    let st = bin()
        .args(["detect", "--sample"])
        .arg(&sample)
        .arg("--scan")
        .arg(&scan)
        .arg("--output")
        .arg(&out)
        .arg("--report")
        .arg(&report)
        .arg("--export-dir")
        .arg(&export)
        .output()
        .unwrap();
    assert!(st.status.success(), "stderr: {}", String::from_utf8_lossy(&st.stderr));
    // not a terminal: nothing extra on stderr
    assert!(st.stderr.is_empty(), "unexpected stderr: {}", String::from_utf8_lossy(&st.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["registration"]["sampleToScan"].as_array().unwrap().len(), 16);
    assert!(json["targets"][0]["path"][0]["excessMm"].is_number());
    assert!(json["targets"][0]["path"][0]["position"]["x"].is_number());
    let resp: DetectResponse = serde_json::from_str(&text).unwrap();
    assert_eq!(resp.targets.len(), 1);
    let m = &resp.registration.as_ref().unwrap().sample_to_scan;
    let truth = grindvis_core::math::iso_to_row_major(&scene.scan_from_sample);
    for (a, b) in m.iter().zip(truth) {
        assert!((a - b).abs() < 0.05, "sampleToScan {a} vs truth {b}");
    }
    assert!(resp.difference_points > 100);
    assert!(resp.timings.as_ref().unwrap().total_ms > 0.0);
    // crest check on the wire values
    let crest = &scene.ridges[0].crest;
    for p in &resp.targets[0].path {
        let q = p.position.as_ref().unwrap();
        let d = crest
            .iter()
            .map(|c| ((c[0] - q.x).powi(2) + (c[1] - q.y).powi(2) + (c[2] - q.z).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(d < 1.0, "path point {d} mm from the crest");
    }
    let png = std::fs::read(&report).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // The report draws the part in the tolerance band's green, the path in black, and text
    // (anti-aliased grey) in the caption under the views.
    let mut dec = png::Decoder::new(std::io::Cursor::new(&png)).read_info().unwrap();
    let mut px = vec![0; dec.output_buffer_size().unwrap()];
    let info = dec.next_frame(&mut px).unwrap();
    let (w, h) = (info.width as usize, info.height as usize);
    let at = |x: usize, y: usize| &px[3 * (y * w + x)..3 * (y * w + x) + 3];
    let count = |ys: std::ops::Range<usize>, f: &dyn Fn(&[u8]) -> bool| {
        ys.flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| f(at(x, y))).count()
    };
    let views = 0..h * 3 / 4;
    assert!(count(views.clone(), &|c| c == [40, 170, 60]) > 5_000, "the deviation map is drawn");
    assert!(count(views, &|c| c == [0, 0, 0]) > 200, "the path is drawn");
    let text = count(h * 3 / 4..h * 3 / 4 + 60, &|c| c[0] == c[1] && c[1] == c[2] && c[0] > 30 && c[0] < 220);
    assert!(text > 200, "the caption's anti-aliased glyphs ({text} grey pixels)");
    for f in ["registered_sample.ply", "difference.ply", "path.ply"] {
        let loaded = grindvis_io::read_file(&export.join(f)).unwrap();
        assert!(!loaded.cloud.is_empty(), "{f} empty");
    }
    // The E57 exports hold the same points as their PLYs (metres on disk, mm read back).
    for f in ["registered_sample", "deviation"] {
        let ply = grindvis_io::read_file(&export.join(format!("{f}.ply"))).unwrap().cloud;
        let e57 = grindvis_io::read_file(&export.join(format!("{f}.e57"))).unwrap();
        assert_eq!(e57.format, grindvis_io::CloudFormat::E57);
        assert_eq!(e57.cloud.len(), ply.len(), "{f}");
        let err = e57
            .cloud
            .points
            .iter()
            .zip(&ply.points)
            .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max))
            .fold(0.0, f32::max);
        assert!(err < 1e-3, "{f}: {err} mm");
    }
    // The offline page holds this Detect: its paths as the JSON answer gives them.
    let view = inlined_view(&export.join("view.html"));
    assert_eq!(view["verdict"], "accepted");
    assert_eq!(view["paths"].as_array().unwrap().len(), resp.targets.len());
    assert_eq!(view["paths"][0]["path"].as_array().unwrap().len(), resp.targets[0].path.len());
    assert_eq!(view["scan"]["total"].as_u64(), Some(scene.scan.len() as u64));
    assert!(view["scan"]["deviationUm"].is_string() && view["sample"]["count"].as_u64() > Some(1000));

    // A refused Detect (a gate no scan passes) exits 3 and exports the refused pose to see why.
    let strict = dir.join("strict.json");
    std::fs::write(&strict, r#"{"minFitness": 0.999}"#).unwrap();
    let refused = dir.join("refused");
    let st = bin()
        .args(["detect", "--sample"])
        .arg(&sample)
        .arg("--scan")
        .arg(&scan)
        .arg("--params")
        .arg(&strict)
        .arg("--export-dir")
        .arg(&refused)
        .output()
        .unwrap();
    assert_eq!(st.status.code(), Some(3), "stderr: {}", String::from_utf8_lossy(&st.stderr));
    let view = inlined_view(&refused.join("view.html"));
    assert_eq!(view["verdict"], "refused");
    assert!(view["message"].as_str().unwrap().contains("0.999"), "{}", view["message"]);
    assert!(view["registration"]["fitness"].as_f64().unwrap() > 0.9);
    std::fs::remove_dir_all(&dir).ok();
}

/// The Detect view inlined in an offline `view.html`.
fn inlined_view(path: &Path) -> serde_json::Value {
    let html = std::fs::read_to_string(path).unwrap();
    let open = r#"<script id="grindvis-view" type="application/json">"#;
    let start = html.find(open).expect("the view's script element") + open.len();
    let end = start + html[start..].find("</script>").unwrap();
    serde_json::from_str(&html[start..end]).unwrap()
}

#[test]
fn bad_inputs_exit_non_zero_with_a_reason() {
    let dir = tmp("bad");
    let (sample, scan, _) = scene_files(&dir, 8);
    let garbage = dir.join("garbage.ply");
    std::fs::write(
        &garbage,
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\nproperty flot x\nend_header\n",
    )
    .unwrap();
    let missing = dir.join("nope.ply");
    let bad_params = dir.join("params.json");
    std::fs::write(&bad_params, r#"{"voxelMm": -2}"#).unwrap();
    let not_json = dir.join("params2.json");
    std::fs::write(&not_json, "voxel = 2").unwrap();
    let cases: Vec<(Vec<&Path>, bool, &str)> = vec![
        (vec![&garbage, &scan], false, "flot"),
        (vec![&missing, &scan], false, "nope.ply"),
        (vec![&sample, &scan, &bad_params], true, "params.voxelMm"),
        (vec![&sample, &scan, &not_json], true, "DetectParams"),
    ];
    for (args, with_params, needle) in cases {
        let mut c = bin();
        c.args(["detect", "--sample"]).arg(args[0]).arg("--scan").arg(args[1]);
        if with_params {
            c.arg("--params").arg(args[2]);
        }
        let out = c.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{needle}: succeeded");
        assert_eq!(err.trim().lines().count(), 1, "reason is not one line: {err}");
        assert!(err.contains(needle), "reason {err:?} does not mention {needle}");
    }
    // the wrong part: registration refused, exit 3
    let other = generate(&grindvis_synth::cuboid([120.0, 80.0, 30.0]), &SceneParams::with_seed(9));
    let other_scan = dir.join("other.ply");
    write_file(&other_scan, &other.scan).unwrap();
    let out = bin().args(["detect", "--sample"]).arg(&sample).arg("--scan").arg(&other_scan).output().unwrap();
    assert_eq!(out.status.code(), Some(3), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    // A registration refusal, whichever of the gate's tests failed first.
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("registration")
            && ["unreliable", "ambiguous", "contradicts the scan"].iter().any(|w| err.contains(w)),
        "{err}"
    );
    assert!(out.stdout.is_empty(), "a refused detect must print no response");
    std::fs::remove_dir_all(&dir).ok();
}

/// `grindvis … | head`: a closed stdout ends the program with exit code 0 and nothing on
/// stderr (it used to panic with a backtrace on the broken pipe).
#[test]
fn a_closed_stdout_exits_zero_quietly() {
    use std::process::Stdio;
    let dir = tmp("pipe");
    let report = dir.join("demo.png");
    let mut child =
        bin().args(["demo", "--report"]).arg(&report).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    // Close the reading end before the first line is written.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr: {stderr}");
    assert!(!stderr.contains("panicked") && !stderr.contains("Broken pipe"), "stderr: {stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `grindvis detect --sample part.stl`: a CAD mesh as the sample, in metres with
/// `--sample-scale 1000`; the export holds the deviation map of every point on the part;
/// a scale of zero and a broken mesh exit 2 with the reason.
#[test]
fn detect_takes_a_cad_mesh_as_the_sample_and_exports_its_deviation_map() {
    let dir = tmp("cad");
    let mesh = grindvis_synth::boss_box(false).mesh;
    let scene = generate(&mesh, &SceneParams { outlier_fraction: 0.0, table: true, ..SceneParams::with_seed(14) });
    let scan = dir.join("scan.ply");
    write_file(&scan, &scene.scan).unwrap();
    let metres = grindvis_core::mesh::TriMesh {
        vertices: mesh.vertices.iter().map(|v| v.map(|c| c / 1000.0)).collect(),
        triangles: mesh.triangles.clone(),
    };
    let mut stl = Vec::new();
    grindvis_io::mesh::write_stl(&mut stl, &metres).unwrap();
    let part = dir.join("part.stl");
    std::fs::write(&part, &stl).unwrap();
    let export = dir.join("export");
    let out = bin()
        .args(["detect", "--sample-scale", "1000", "--sample"])
        .arg(&part)
        .arg("--scan")
        .arg(&scan)
        .arg("--export-dir")
        .arg(&export)
        .output()
        .unwrap();
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let resp: DetectResponse = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(resp.targets.len(), scene.ridges.len());
    // The deviation map: the part's points, not the table's, coloured green where within
    // the band.
    let map = grindvis_io::read_file(&export.join("deviation.ply")).unwrap().cloud;
    let table = scene.kinds.iter().filter(|k| **k == grindvis_synth::PointKind::Table).count();
    let part_points = scene.kinds.iter().filter(|k| **k == grindvis_synth::PointKind::Part).count();
    assert!(table > 1000, "{table} table points");
    assert!(map.len() > part_points * 8 / 10 && map.len() < scene.scan.len() - table, "{} map points", map.len());
    let bytes = std::fs::read(export.join("deviation.ply")).unwrap();
    let header = String::from_utf8_lossy(&bytes[..400.min(bytes.len())]);
    assert!(header.contains("property uchar red"), "{header}");
    // Refusals, one line each.
    for (args, needle) in [(vec!["--sample-scale", "0"], "--sample-scale"), (vec![], "triangle 3")] {
        let mut broken = stl.clone();
        let at = 84 + 50 * 3 + 12;
        broken[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let bad = dir.join("broken.stl");
        std::fs::write(&bad, &broken).unwrap();
        let out =
            bin().args(["detect"]).args(&args).arg("--sample").arg(&bad).arg("--scan").arg(&scan).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{needle}: {err}");
        assert!(err.contains(needle), "{err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
