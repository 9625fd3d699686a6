//! The shipped whole-frame person detector (`models/sar_detect.onnx`) through ONNX Runtime on
//! real frames of `data-sample/`: the same boxes as the training script's decoder, a labelled
//! person found inside its box, `eval-boxes` on the labelled sample, and bad model and label
//! files refused with their path. Needs the runtime library: run `. scripts/setup.sh` first.

use detector::boxes::{Corners, PERSON_CLASS, read_labels};
use detector::dataset::OwnedImage;
use detector::eval_boxes::{EvalError, evaluate};
use detector::model::FrameModel;
use detector::persons::{PersonDetector, is_person_card};
use detector::{DetectorError, card::CardError};
use serde::Deserialize;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("crate lies in the workspace")
        .to_path_buf()
}

fn model() -> PathBuf {
    repo().join("models/sar_detect.onnx")
}

#[derive(Deserialize)]
struct Reference {
    frames: Vec<ReferenceFrame>,
}

#[derive(Deserialize)]
struct ReferenceFrame {
    file: String,
    frame_score_calibrated: f64,
    top5: Vec<ReferenceBox>,
}

#[derive(Deserialize)]
struct ReferenceBox {
    cx: f64,
    cy: f64,
    w: f64,
    h: f64,
    score: f64,
}

/// Raw peak scores below this are far under any threshold the card can choose.
const WEAK_PEAK: f64 = 0.3;

/// Every sample frame gives the training script's top-5 boxes (its own ONNX Runtime run on
/// Pillow-decoded pixels): centres and sizes within a pixel (within 5 px for a peak under
/// [`WEAK_PEAK`]), calibrated scores within 0.03 (the two JPEG decoders differ by a grey level
/// here and there, and the Platt slope of about 3 magnifies a raw difference of 0.005), and the
/// calibrated frame score.
#[test]
fn boxes_match_the_training_scripts_decoder() {
    let text = std::fs::read_to_string(repo().join("training/logs/sar_detect_reference.json"))
        .expect("reference file");
    let reference: Reference = serde_json::from_str(&text).expect("reference JSON");
    assert!(reference.frames.len() >= 20);
    let mut det = PersonDetector::load(&model(), Some(2)).expect("load the person detector");
    let platt = det.card().calibration;
    for f in &reference.frames {
        let img = OwnedImage::open(&repo().join(&f.file)).expect("decode sample frame");
        let v = det.detect(&img.frame().expect("frame")).expect("detect");
        assert!(
            (f64::from(v.score) - f.frame_score_calibrated).abs() < 0.03,
            "{}: frame score {} against {}",
            f.file,
            v.score,
            f.frame_score_calibrated
        );
        for want in &f.top5 {
            // Near-equal peaks may swap places between the decoders: look the box up.
            let calibrated = f64::from(platt.apply(want.score as f32));
            // The two sides decode the JPEG with different libraries; a weak peak's box
            // regressions move with those few grey levels (a raw 0.17 peak by 2-4 px), so
            // only a peak that could reach a threshold is held to a pixel.
            let px = if want.score >= WEAK_PEAK { 1.0 } else { 5.0 };
            let found = v.persons.iter().take(10).any(|p| {
                (f64::from(p.centre_x) - want.cx).abs() < px
                    && (f64::from(p.centre_y) - want.cy).abs() < px
                    && (f64::from(p.width) - want.w).abs() < px
                    && (f64::from(p.height) - want.h).abs() < px
                    && (f64::from(p.score) - calibrated).abs() < 0.03
            });
            assert!(
                found,
                "{}: no box like ({}, {}) {}x{} {:.3}",
                f.file, want.cx, want.cy, want.w, want.h, calibrated
            );
        }
    }
}

/// The sample's labelled night frame at 110 m: the strongest person the detector reports
/// lies inside one of the frame's labelled `Person` boxes.
#[test]
fn a_labelled_person_is_found_inside_its_box() {
    let frame = repo().join("data-sample/sar_frames_val/person/1_110_30_0_02536.jpg");
    let img = OwnedImage::open(&frame).expect("decode");
    let labels = read_labels(&frame.with_extension("txt"), img.width, img.height).expect("labels");
    let persons: Vec<Corners> = labels
        .iter()
        .filter(|l| l.class == PERSON_CLASS)
        .map(|l| l.bounds)
        .collect();
    assert!(!persons.is_empty());
    let mut det = FrameModel::load(&model(), 2, 0.25, 640, 512).expect("load");
    let answer = det.judge(&img.frame().expect("frame")).expect("judge");
    let best = answer.persons.first().expect("a person reported");
    assert!(
        persons
            .iter()
            .any(|b| b.contains(f64::from(best.centre_x), f64::from(best.centre_y))),
        "best box at ({}, {}) is in none of {persons:?}",
        best.centre_x,
        best.centre_y
    );
    assert!(
        answer.positive,
        "score {} below {}",
        answer.score, answer.threshold
    );
}

/// `eval-boxes` on the labelled sample: every frame and person counted, AP50 defined.
#[test]
fn eval_boxes_counts_the_labelled_sample() {
    let mut det = PersonDetector::load(&model(), Some(2)).expect("load");
    let report = evaluate(&mut det, &repo().join("data-sample/sar_frames_val")).expect("evaluate");
    assert_eq!(report.all.frames, 24);
    assert_eq!((report.person_frames, report.empty_frames), (12, 12));
    assert_eq!(report.all.persons, 87);
    let ap = report.all.ap50.expect("AP50");
    assert!((0.0..=1.0).contains(&ap));
    eprintln!("{}", report.table());
}

/// A frame without its label file, and a label file with a bad line, are refused naming the
/// file (and line).
#[test]
fn bad_label_files_are_refused_with_their_path() {
    let dir = std::env::temp_dir().join(format!("evalboxes{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("images")).expect("mkdir");
    std::fs::create_dir_all(dir.join("labels")).expect("mkdir");
    let src = repo().join("data-sample/sar_frames_val/none/0_100_30_0_08079.jpg");
    std::fs::copy(&src, dir.join("images/a.jpg")).expect("copy");
    let mut det = PersonDetector::load(&model(), Some(1)).expect("load");
    let e = evaluate(&mut det, &dir).expect_err("no label");
    assert!(matches!(e, EvalError::NoLabel { .. }), "{e}");
    assert!(e.to_string().contains("a.txt"), "{e}");
    std::fs::write(dir.join("labels/a.txt"), "0 0.5 0.5 0.1\n").expect("write");
    let e = evaluate(&mut det, &dir).expect_err("bad line").to_string();
    assert!(
        e.contains("a.txt:1") && e.contains("expected 5 fields"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).expect("clean up");
}

/// A classifier's card is not taken for a person detector's, and a detector card that does
/// not fit its network, or is missing its model, is refused with the reason.
#[test]
fn bad_model_files_are_refused() {
    assert!(is_person_card(&model().with_extension("json")));
    assert!(!is_person_card(&repo().join("models/sar.json")));
    let dir = std::env::temp_dir().join(format!("badperson{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("mkdir");
    let card = std::fs::read_to_string(model().with_extension("json")).expect("card");
    let mut json: serde_json::Value = serde_json::from_str(&card).expect("card JSON");
    // No model file beside the card.
    std::fs::write(dir.join("missing.json"), &card).expect("write");
    assert!(matches!(
        PersonDetector::load(&dir.join("missing.onnx"), Some(1)),
        Err(DetectorError::ModelMissing(_))
    ));
    // A card whose heatmap shape does not fit its input.
    json["outputs"]["heatmap"]["shape"] = serde_json::json!([1, 1, 64, 80]);
    std::fs::write(dir.join("bad.json"), json.to_string()).expect("write");
    std::fs::copy(model(), dir.join("bad.onnx")).expect("copy");
    let e = PersonDetector::load(&dir.join("bad.onnx"), Some(1)).expect_err("bad shape");
    assert!(
        matches!(&e, DetectorError::Card(CardError::Invalid { reason, .. }) if reason.contains("outputs.heatmap.shape")),
        "{e}"
    );
    // Something that is not an ONNX model at all.
    std::fs::write(dir.join("junk.json"), &card).expect("write");
    std::fs::write(dir.join("junk.onnx"), b"not a model").expect("write");
    let e = PersonDetector::load(&dir.join("junk.onnx"), Some(1)).expect_err("junk");
    assert!(matches!(e, DetectorError::Ort { .. }), "{e}");
    std::fs::remove_dir_all(&dir).expect("clean up");
}
