use std::time::Instant;
fn main() {
    let p = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let (mut r, mut b, mut w, mut f) = (f64::MAX, f64::MAX, f64::MAX, f64::MAX);
    let bytes = std::fs::read(&p).unwrap();
    for _ in 0..10 {
        let t = Instant::now();
        ulog_import::source::ulog::frame_only(&bytes);
        f = f.min(t.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let log = ulog_import::source::read_path(&p, &ulog_import::meaning::NEEDED_TOPICS).unwrap();
        let t1 = Instant::now();
        let imp = ulog_import::meaning::build(&p, &log, None, &Default::default()).unwrap();
        let t2 = Instant::now();
        ustar_episode::write_episodes(std::path::Path::new("/work/main/work-data/tmpex/x.csv"), &imp.episodes).unwrap();
        let t3 = Instant::now();
        r = r.min((t1 - t0).as_secs_f64()); b = b.min((t2 - t1).as_secs_f64()); w = w.min((t3 - t2).as_secs_f64());
    }
    println!("min: frame {:.1} ms read {:.1} ms build {:.1} ms write {:.1} ms", f*1e3, r * 1e3, b * 1e3, w * 1e3);
}
