//! Decodes a store to level 0 repeatedly and prints the time per run: the
//! loop to put under `perf record` when working on decode speed. `cargo
//! run -p volstream-store --release --example decode_loop -- STORE_DIR
//! [RUNS [THREADS]]` (one thread unless told).

use std::time::Instant;
use volstream_store::Store;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = args
        .next()
        .ok_or("usage: decode_loop STORE_DIR [RUNS [THREADS]]")?;
    let runs: usize = args.next().map_or(Ok(10), |r| r.parse())?;
    let threads: usize = args.next().map_or(Ok(1), |t| t.parse())?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let store = Store::open(std::path::Path::new(&dir))?;
    let bytes = store.manifest().original_bytes as f64;
    for _ in 0..runs {
        let t = Instant::now();
        let v = pool.install(|| store.decode(0, None))?;
        let s = t.elapsed().as_secs_f64();
        println!(
            "{:.4} s  {:.0} MB/s  ({} bytes)",
            s,
            bytes / s / 1e6,
            v.data().len()
        );
    }
    Ok(())
}
