//! `ustar shadow` speed: prediction latency (p50, p99) of `predict_one` and of the
//! streaming predictor the shadow uses (at float64 and float32, `--precision`), against the 1 ms target and the 20 ms real-time
//! budget, the replay rate through `file:`, and the fastest sustained UDP replay rate
//! with no lost frames (the PX4 capture in tests/data/mavlink sent over
//! loopback by a sender thread at increasing multiples of its recorded pace).
//!
//! Run: `cargo bench --bench shadow_bench` (model: `$USTAR_CI_MODEL`, else
//! `models/e5-default`, else `work-data/early-model/e5`).

use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ustar::model::{Model, Precision};
use ustar::shadow::score::percentile;
use ustar::shadow::{self, Config, Predictor};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn model_dir() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("USTAR_CI_MODEL") {
        return Some(PathBuf::from(p));
    }
    [
        root().join("models/e5-default"),
        root().join("work-data/early-model/e5"),
    ]
    .into_iter()
    .find(|p| p.join("model.json").is_file())
}

/// The frames of a .tlog (8-byte big-endian µs timestamp + one raw frame per record).
fn tlog_frames(data: &[u8]) -> Vec<(u64, Vec<u8>)> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos + 11 <= data.len() {
        let ts = u64::from_be_bytes(data[pos..pos + 8].try_into().unwrap());
        let n = match data[pos + 8] {
            0xFD => 12 + data[pos + 9] as usize + if data[pos + 10] & 1 != 0 { 13 } else { 0 },
            0xFE => 8 + data[pos + 9] as usize,
            _ => break,
        };
        if pos + 8 + n > data.len() {
            break;
        }
        out.push((ts, data[pos + 8..pos + 8 + n].to_vec()));
        pos += 8 + n;
    }
    out
}

fn main() {
    let Some(dir) = model_dir() else {
        println!("shadow_bench: SKIPPED: no model ($USTAR_CI_MODEL, models/e5-default, work-data/early-model/e5)");
        return;
    };
    let model = Model::load(&dir).expect("model loads");
    let h = model.history();
    println!("shadow_bench: model {} (history {h})", dir.display());

    // 1. prediction latency over sliding windows of a synthetic flight
    let (x, u, w) = ustar::model::fixture::synthetic_flight(h + 3000, 7);
    for k in 0..200 {
        std::hint::black_box(Predictor::predict(
            &model,
            &x[k..k + h],
            &u[k..k + h],
            &w[k..k + h],
        ));
    }
    let mut lat = Vec::with_capacity(3000);
    for k in 0..3000 {
        let t0 = Instant::now();
        std::hint::black_box(Predictor::predict(
            &model,
            &x[k..k + h],
            &u[k..k + h],
            &w[k..k + h],
        ));
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let (p50, p99) = (
        percentile(&lat, 50.0).unwrap(),
        percentile(&lat, 99.0).unwrap(),
    );
    println!(
        "prediction latency: p50 {p50:.1} µs, p99 {p99:.1} µs over {} calls",
        lat.len()
    );
    println!(
        "  p99 / 1 ms target = {:.3} ({}); 20 ms real-time budget / p50 = {:.1}x",
        p99 / 1000.0,
        if p99 < 1000.0 { "met" } else { "NOT met" },
        20_000.0 / p50
    );

    // 1b. the streaming predictor the shadow uses: one push + predict per row, same
    // windows, at each `--precision`.
    for prec in [Precision::F64, Precision::F32] {
        let m = model.clone().with_precision(prec);
        let mut st = m.stream();
        for k in 0..h - 1 {
            st.push(&x[k], &u[k], &w[k]);
        }
        let mut lat_s = Vec::with_capacity(3000);
        for k in 0..3000 {
            let t = k + h - 1;
            let t0 = Instant::now();
            st.push(&x[t], &u[t], &w[t]);
            std::hint::black_box(st.predict());
            lat_s.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        let (s50, s99) = (
            percentile(&lat_s, 50.0).unwrap(),
            percentile(&lat_s, 99.0).unwrap(),
        );
        let p = prec.as_str();
        println!("streaming prediction {p} (push + predict, as in the shadow --precision {p}): p50 {s50:.1} µs, p99 {s99:.1} µs over {} rows", lat_s.len());
        println!(
            "  predict_one p50 / streaming p50 = {:.2}x; p99 / 1 ms target = {:.3} ({})",
            p50 / s50,
            s99 / 1000.0,
            if s99 < 1000.0 { "met" } else { "NOT met" }
        );
    }

    // 2. replay through file: as fast as possible
    let tlog = root().join("tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog");
    let airframe =
        ustar_airframe::AirframeFile::read(&root().join("airframes/px4_sih_airplane.toml"))
            .expect("bundled airframe file");
    let base = Config {
        airframe: Some(airframe),
        quiet: true,
        tty: Some(false),
        ..Config::default()
    };
    let cfg = Config {
        connect: format!("file:{}", tlog.display()),
        ..base.clone()
    };
    let t0 = Instant::now();
    let file = shadow::run(
        &cfg,
        &model,
        &mut std::io::sink(),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("file: replay");
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "file: replay: {:.1} s of flight ({} rows, {} predictions) in {wall:.2} s = {:.0}x real time (target >= 100x)",
        file.vehicle_span_s,
        file.rows,
        file.scored_steps,
        file.vehicle_span_s / wall
    );

    // 2b. the same pipeline with a free predictor (Persistence), to separate link, assembly
    // and scoring from the model's forward pass
    struct Hold(usize);
    impl Predictor for Hold {
        fn history(&self) -> usize {
            self.0
        }
        fn dt(&self) -> f64 {
            0.02
        }
        fn predict(&self, x: &[[f64; 12]], _u: &[[f64; 4]], _w: &[[f64; 3]]) -> shadow::Prediction {
            shadow::Prediction {
                mean: *x.last().unwrap(),
                std: None,
            }
        }
    }
    let t0 = Instant::now();
    let free = shadow::run(
        &cfg,
        &Hold(h),
        &mut std::io::sink(),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("file: replay");
    let wall_free = t0.elapsed().as_secs_f64();
    println!(
        "file: replay without the model (Persistence): {:.0}x real time; the model's forward pass takes {:.0} % of the model run",
        free.vehicle_span_s / wall_free,
        100.0 * (1.0 - wall_free / wall).max(0.0)
    );

    // 3. sustained UDP replay: the fastest multiple of the recorded pace with no lost frame
    let frames = tlog_frames(&std::fs::read(&tlog).unwrap());
    let mut best = None;
    for speed in [25.0, 50.0, 100.0, 200.0, 400.0] {
        let port = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let cfg = Config {
            connect: format!("udpin:127.0.0.1:{port}"),
            exit_after_silence: Some(0.5),
            duration: Some(60.0),
            ..base.clone()
        };
        let frames = frames.clone();
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(200));
            let s = UdpSocket::bind("127.0.0.1:0").unwrap();
            let t0 = Instant::now();
            let ts0 = frames[0].0;
            for (ts, f) in &frames {
                let due = Duration::from_secs_f64((ts - ts0) as f64 * 1e-6 / speed);
                let el = t0.elapsed();
                if due > el + Duration::from_micros(500) {
                    std::thread::sleep(due - el);
                }
                let _ = s.send_to(f, ("127.0.0.1", port));
            }
            t0.elapsed().as_secs_f64()
        });
        let sum = shadow::run(
            &cfg,
            &model,
            &mut std::io::sink(),
            Arc::new(AtomicBool::new(false)),
        )
        .expect("udp replay");
        let send_s = sender.join().unwrap();
        let lost = sum.link_stats.lost_frames;
        let complete = lost == 0 && sum.rows == file.rows;
        println!(
            "udp replay at {speed:>5}x: sent in {send_s:.2} s, lost {lost} frames, rows {} of {} -> {}",
            sum.rows,
            file.rows,
            if complete { "no drops" } else { "drops" }
        );
        if complete {
            best = Some(speed);
        } else {
            break;
        }
    }
    let file_rate = file.vehicle_span_s / wall;
    match best {
        Some(s) => println!("60 s capture over UDP with no lost frame: up to {s}x its pace (the reader thread buffers bursts)"),
        None => println!("60 s capture over UDP with no lost frame: below 25x its pace"),
    }
    // what can be kept up indefinitely is bounded by the processing rate, i.e. the file: rate
    match best.map(|s| s.min(file_rate)) {
        Some(r) => println!(
            "fastest sustained replay with no drops: {r:.0}x real time (target >= 100x: {})",
            if r >= 100.0 { "met" } else { "NOT met" }
        ),
        None => println!(
            "fastest sustained replay with no drops: below 25x real time (target >= 100x: NOT met)"
        ),
    }
}
