//! Missing provisioning gives one-line errors naming the missing file. Runs in its own test
//! binary because it points PLUMB_CACHE elsewhere for the whole process.

use plumb_features::{Aliked, AlikedOptions, FeaturesError, LightGlue, LightGlueOptions};

#[test]
fn missing_library_and_models_are_named_in_the_error() {
    let real_ort = plumb_features::locate::ort_library_path();
    let tmp = tempfile::tempdir().unwrap();
    plumb_features::locate::set_cache_dir(tmp.path()).unwrap();

    let err = Aliked::new(AlikedOptions::default()).err().expect("no library yet");
    assert!(matches!(err, FeaturesError::LibraryMissing(_)), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("libonnxruntime.so.1.31.1") && msg.contains("setup.sh"), "{msg}");

    // Library present (linked in from the real cache), models absent.
    let ort_dir = plumb_features::locate::ort_library_path();
    std::fs::create_dir_all(ort_dir.parent().unwrap()).unwrap();
    std::os::unix::fs::symlink(&real_ort, &ort_dir).unwrap();
    let err = LightGlue::new(LightGlueOptions::default()).err().expect("no models");
    assert!(matches!(err, FeaturesError::ModelMissing(_)), "{err}");
    assert!(err.to_string().contains("manifest.json"), "{err}");

    // A models folder of another format is refused, not half-read.
    let models = plumb_features::locate::models_dir();
    std::fs::create_dir_all(&models).unwrap();
    std::fs::write(models.join("manifest.json"), "{\"format\": 0}").unwrap();
    let err = Aliked::new(AlikedOptions::default()).err().expect("wrong format");
    assert!(matches!(err, FeaturesError::ModelFormat { .. }), "{err}");

    // Right format, file missing: the error names the file.
    std::fs::write(models.join("manifest.json"), format!("{{\"format\": {}}}", plumb_features::locate::MODEL_FORMAT)).unwrap();
    let err = Aliked::new(AlikedOptions::default()).err().expect("no graph");
    assert!(err.to_string().contains("aliked-n16.dense.onnx"), "{err}");
    let err = Aliked::new(AlikedOptions { model: "aliked-x99".into(), ..Default::default() }).err().unwrap();
    assert!(matches!(err, FeaturesError::UnknownModel(_)), "{err}");
}
