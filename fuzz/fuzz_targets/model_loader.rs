#![no_main]
//! Any text: the model loader returns a usable model or a clean error.
use libfuzzer_sys::fuzz_target;
use tamcal::calibrate::Correction;
use tamcal::model_file::ModelFile;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok((_, model)) = ModelFile::from_json(&text, "fuzz.json") {
        let _ = model.correct(&[[1.0, 2.0, 3.0]]);
    }
});
