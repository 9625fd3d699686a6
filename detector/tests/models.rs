//! Integration tests on the shipped models (`models/*.onnx`) and image sample (`data-sample/`),
//! through ONNX Runtime. Needs the runtime library: run `. scripts/setup.sh` first.

use detector::dataset::{OwnedImage, list_class_folders};
use detector::{ConfusionMatrix, Detector, DetectorError, DetectorOptions};
use messages::{FrameRef, PixelFormat};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("crate lies in the workspace")
        .to_path_buf()
}

fn model(name: &str) -> PathBuf {
    repo().join("models").join(format!("{name}.onnx"))
}

/// Classifies every image of `data-sample/<dir>` and returns the confusion matrix.
fn eval_sample(name: &str, dir: &str) -> ConfusionMatrix {
    let mut det = Detector::load(&model(name)).expect("load shipped model");
    let classes = det.card().classes.clone();
    let samples = list_class_folders(&repo().join("data-sample").join(dir), &classes)
        .expect("list data-sample");
    let mut cm = ConfusionMatrix::new(&classes);
    for s in &samples {
        let img = OwnedImage::open(&s.path).expect("decode sample image");
        let c = det
            .classify(&img.frame().expect("frame"))
            .expect("classify");
        cm.add(s.class_index, c.class_index);
    }
    eprintln!("{name} on data-sample/{dir}:\n{}", cm.report());
    cm
}

#[test]
fn fire_model_classifies_the_sample_well_above_chance() {
    let cm = eval_sample("fire", "fire");
    assert_eq!(cm.total(), 60);
    // Chance is 1/3; a random classifier reaches 0.6 on 60 images with probability < 1e-4.
    assert!(cm.accuracy() >= 0.6, "accuracy {}", cm.accuracy());
}

#[test]
fn sar_model_classifies_the_sample_well_above_chance() {
    let cm = eval_sample("sar", "sar");
    assert_eq!(cm.total(), 100);
    // Chance is 1/2 (50 + 50 tiles); a random classifier reaches 0.7 with probability < 1e-4.
    assert!(cm.accuracy() >= 0.7, "accuracy {}", cm.accuracy());
}

#[test]
fn pretrained_backbones_classify_the_sample_well_above_chance() {
    let cm = eval_sample("fire_effnet", "fire");
    assert_eq!(cm.total(), 60);
    assert!(
        cm.accuracy() >= 0.7,
        "fire_effnet accuracy {}",
        cm.accuracy()
    );
}

#[test]
fn baselines_load_and_beat_chance() {
    let cm = eval_sample("fire_cnn", "fire");
    assert!(cm.accuracy() >= 0.5, "fire_cnn accuracy {}", cm.accuracy());
    let cm = eval_sample("sar_cnn", "sar");
    assert!(cm.accuracy() >= 0.6, "sar_cnn accuracy {}", cm.accuracy());
}

/// The Rust preprocessing + ONNX Runtime must agree with the Python reference (Pillow resize,
/// onnxruntime) that `training/reference.py` wrote into each card.
#[test]
fn rust_pipeline_matches_the_python_reference_outputs() {
    for name in ["fire", "sar", "fire_cnn", "sar_cnn", "fire_effnet"] {
        let card_text =
            std::fs::read_to_string(model(name).with_extension("json")).expect("read card");
        let card: serde_json::Value = serde_json::from_str(&card_text).expect("card JSON");
        let refs = card["reference_outputs"]
            .as_array()
            .unwrap_or_else(|| panic!("{name}.json has no reference_outputs"));
        assert!(refs.len() >= 4, "{name}: too few references");
        let mut det = Detector::load(&model(name)).expect("load");
        let mut worst = 0f32;
        for r in refs {
            let file = repo().join(r["file"].as_str().expect("file"));
            let want: Vec<f32> = r["probabilities"]
                .as_array()
                .expect("probabilities")
                .iter()
                .map(|v| v.as_f64().expect("number") as f32)
                .collect();
            let img = OwnedImage::open(&file).expect("decode");
            let got = det
                .classify(&img.frame().expect("frame"))
                .expect("classify");
            for (a, b) in got.probabilities.iter().zip(&want) {
                worst = worst.max((a - b).abs());
            }
        }
        eprintln!("{name}: largest probability difference to the Python reference {worst:.4}");
        // Pillow and fast_image_resize round differently; anything structural (channel order,
        // normalisation, layout) gives differences of 0.1 and more.
        assert!(worst < 0.03, "{name}: largest difference {worst}");
    }
}

fn card_with(name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let text = std::fs::read_to_string(model(name).with_extension("json")).expect("read card");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("card JSON");
    edit(&mut v);
    let p = std::env::temp_dir().join(format!(
        "detector-card-{}-{name}-{}.json",
        std::process::id(),
        rand_suffix()
    ));
    std::fs::write(&p, serde_json::to_string(&v).expect("serialise")).expect("write card");
    p
}

fn rand_suffix() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    N.fetch_add(1, Ordering::Relaxed)
}

fn load_with_card(name: &str, card: &Path) -> Result<Detector, DetectorError> {
    Detector::load_with(
        &model(name),
        &DetectorOptions {
            card: Some(card.to_path_buf()),
            threads: Some(1),
        },
    )
}

#[test]
fn input_shape_mismatch_is_refused_with_a_clear_error() {
    let card = card_with("fire", |v| v["input"]["height"] = 128.into());
    let err = load_with_card("fire", &card).expect_err("must refuse");
    let msg = err.to_string();
    assert!(matches!(err, DetectorError::ShapeMismatch { .. }), "{msg}");
    assert!(
        msg.contains("[?, 3, 256, 512]") && msg.contains("[batch, 3, 128, 512]"),
        "{msg}"
    );
    let _ = std::fs::remove_file(card);
}

#[test]
fn class_count_mismatch_is_refused() {
    // The SAR model has two outputs; a card with three classes does not fit it.
    let card = card_with("sar", |v| {
        v["classes"] = serde_json::json!(["person", "dog", "spare"]);
    });
    let err = load_with_card("sar", &card).expect_err("must refuse");
    assert!(err.to_string().contains("output"), "{err}");
    let _ = std::fs::remove_file(card);
}

#[test]
fn wrong_input_name_is_refused() {
    let card = card_with("sar", |v| v["input"]["name"] = "pixels".into());
    let err = load_with_card("sar", &card).expect_err("must refuse");
    assert!(err.to_string().contains("\"pixels\""), "{err}");
    let _ = std::fs::remove_file(card);
}

/// The card's temperature T divides the logits: at T = 2 the probabilities are
/// softmax(ln p / 2) of the uncalibrated p (ln p is the logits up to a constant).
#[test]
fn the_cards_temperature_scales_the_logits() {
    let file = repo().join("data-sample/fire/smoke");
    let image = std::fs::read_dir(&file)
        .expect("list")
        .map(|e| e.expect("entry").path())
        .min()
        .expect("a sample image");
    let img = OwnedImage::open(&image).expect("decode");
    let frame = img.frame().expect("frame");
    let plain = card_with("fire", |v| {
        v.as_object_mut().map(|o| o.remove("calibration"));
    });
    let hot = card_with("fire", |v| {
        v["calibration"] = serde_json::json!({"temperature": 2.0});
    });
    let p = load_with_card("fire", &plain)
        .expect("load")
        .classify(&frame)
        .expect("classify")
        .probabilities;
    let q = load_with_card("fire", &hot)
        .expect("load")
        .classify(&frame)
        .expect("classify")
        .probabilities;
    let halved: Vec<f32> = p.iter().map(|x| x.ln() / 2.0).collect();
    let want = detector::softmax(&halved);
    for (a, b) in q.iter().zip(&want) {
        assert!(
            (a - b).abs() < 1e-4,
            "T = 2 gave {q:?}, want {want:?} (T = 1: {p:?})"
        );
    }
    assert!(
        p.iter().zip(&q).any(|(a, b)| (a - b).abs() > 1e-3),
        "the temperature changed nothing: {p:?}"
    );
    let _ = std::fs::remove_file(plain);
    let _ = std::fs::remove_file(hot);
}

#[test]
fn missing_model_file_is_reported() {
    let card = model("fire").with_extension("json");
    let err = Detector::load_with(
        &repo().join("models/nonexistent.onnx"),
        &DetectorOptions {
            card: Some(card),
            threads: None,
        },
    )
    .expect_err("must fail");
    assert!(err.to_string().contains("nonexistent.onnx"), "{err}");
}

#[test]
fn every_pixel_format_and_camera_size_classifies() {
    for name in ["fire", "sar"] {
        let mut det = Detector::load(&model(name)).expect("load");
        for format in PixelFormat::ALL {
            for (w, h) in [(640u32, 512u32), (1920, 1080), (100, 37)] {
                let px = detector::bench::synthetic_frame(w, h, format, 3);
                let f = FrameRef::packed(w, h, format, &px).expect("frame");
                let c = det.classify(&f).expect("classify");
                let sum: f32 = c.probabilities.iter().sum();
                assert!((sum - 1.0).abs() < 1e-4, "{name} {format} {w}x{h}: {sum}");
                assert_eq!(c.probabilities.len(), det.card().classes.len());
            }
        }
    }
}

#[test]
fn gray_and_rgb_versions_of_a_gray_image_agree() {
    // A thermal tile sent as RGB (three equal channels) must classify like the Gray8 original.
    let mut det = Detector::load(&model("sar")).expect("load");
    let dir = repo().join("data-sample/sar/person");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("list")
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    let img = OwnedImage::open(&files[0]).expect("decode");
    assert_eq!(img.format, PixelFormat::Gray8);
    let rgb: Vec<u8> = img.pixels.iter().flat_map(|&v| [v, v, v]).collect();
    let a = det.classify(&img.frame().expect("frame")).expect("gray");
    let b = det
        .classify(&FrameRef::packed(img.width, img.height, PixelFormat::Rgb8, &rgb).expect("frame"))
        .expect("rgb");
    for (x, y) in a.probabilities.iter().zip(&b.probabilities) {
        assert!((x - y).abs() < 1e-3, "{a:?} vs {b:?}");
    }
}

/// `detector frame-roc --write` measures the ROC on whole frames, as the stage classifies them,
/// and writes it into the card with the planner's rates at the card's threshold.
#[test]
fn frame_roc_is_measured_on_whole_frames_and_written_into_the_card() {
    let dir = std::env::temp_dir().join(format!("detector-frame-roc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let onnx = dir.join("m.onnx");
    std::fs::copy(model("sar"), &onnx).expect("copy model");
    let mut card: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(model("sar").with_extension("json")).expect("card"),
    )
    .expect("card JSON");
    card["roc"] = serde_json::json!([{"threshold": 0.5, "e_d": 0.2, "e_f": 0.1}]);
    card.as_object_mut().map(|o| o.remove("roc_source"));
    card["planner"]["threshold"] = serde_json::json!(0.5);
    std::fs::write(dir.join("m.json"), card.to_string()).expect("write card");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_detector"))
        .args(["frame-roc", "--threads", "1", "--write", "--model"])
        .arg(&onnx)
        .arg(repo().join("data-sample/sar_frames_val"))
        .output()
        .expect("the detector binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("12 with a target, 12 without"), "{stdout}");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("m.json")).expect("card"))
            .expect("JSON");
    let roc = written["roc"].as_array().expect("roc");
    assert_eq!(roc.len(), detector::roc::THRESHOLDS.len());
    assert_eq!(written["tile_roc"][0]["e_d"], serde_json::json!(0.2));
    assert_eq!(written["roc_source"], serde_json::json!("whole frames"));
    let half = roc
        .iter()
        .find(|p| p["threshold"] == serde_json::json!(0.5))
        .expect("the 0.5 point");
    assert_eq!(half["targets"], serde_json::json!(12));
    assert_eq!(written["planner"]["e_f"], half["e_f"]);
    // The written card loads, and the detector reports at its threshold.
    Detector::load(&onnx).expect("the written card is valid");
    let _ = std::fs::remove_dir_all(&dir);
}
