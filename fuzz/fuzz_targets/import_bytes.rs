//! Fuzz target: any byte string through the whole ULog import (framing, px4-ulog
//! parsing, decoding, meaning layer). It must return `Ok` or a typed error, never panic,
//! and never allocate without bound (libFuzzer's -rss_limit_mb catches that).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use ulog_import::{import_ulog_bytes, ImportOptions};

fuzz_target!(|data: &[u8]| {
    let _ = import_ulog_bytes(Path::new("fuzz.ulg"), data, &ImportOptions::default());
});
