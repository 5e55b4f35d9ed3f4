#![no_main]
//! Any bytes: the CSV reader returns a dataset of finite numbers or a clean error.
use libfuzzer_sys::fuzz_target;
use tamcal::dataset::{Dataset, VectorColumns};

fuzz_target!(|data: &[u8]| {
    if let Ok(ds) = Dataset::from_reader(data, "fuzz.csv", &VectorColumns::default()) {
        assert!(ds.readings.iter().flatten().all(|v| v.is_finite()));
    }
});
