//! Import throughput: a bag of 640x480 JPEG `CompressedImage`s at 30 Hz with Ackermann commands
//! at 50 Hz, imported to 66x200 RGB frames (both passes, the dataset written), as JSON.
//!
//! `cargo run -p fil-ros2 --example bench_import [-- FRAMES [REPEATS]]` (default 2000 frames, 3
//! repeats; the best and median are reported). The dev profile builds fil-ros2 and its decoders
//! at opt-level 3. The threads are rayon's (all cores; `RAYON_NUM_THREADS` to change).

use std::time::Instant;

use fil_ros2::{import, synthetic, ImportOptions};

/// A 640x480 road-like scene with texture, different per `k`, as JPEG quality 85.
fn jpeg(k: u32) -> Vec<u8> {
    let (w, h) = (640u32, 480u32);
    let mut px = Vec::with_capacity((w * h * 3) as usize);
    let mut z = 0x9E37_79B9u32.wrapping_mul(k + 1);
    for y in 0..h {
        for x in 0..w {
            z ^= z << 13;
            z ^= z >> 17;
            z ^= z << 5;
            let noise = (z % 24) as i32 - 12;
            let (r, g, b) = if y < h * 2 / 5 {
                (110, 150, 200 - (y / 4) as i32)
            } else {
                let centre = w as i32 / 2 + (k as i32 % 40 - 20) * (y as i32 - 192) / 100;
                let d = (x as i32 - centre).abs();
                let lane = d < 4 || (d > 200 && d < 208);
                if lane {
                    (230, 230, 230)
                } else {
                    (90 + (x / 20 % 3) as i32 * 8, 90, 95)
                }
            };
            let c = |v: i32| (v + noise).clamp(0, 255) as u8;
            px.extend_from_slice(&[c(r), c(g), c(b)]);
        }
    }
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, 85);
    enc.encode(&px, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .expect("encode jpeg");
    out
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(2000);
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let dir = tempfile::tempdir().expect("temp dir");
    let bag = dir.path().join("bench.mcap");
    let jpegs: Vec<Vec<u8>> = (0..16).map(jpeg).collect();
    let period = 1_000_000_000 / 30;
    let cam: Vec<(u64, Vec<u8>)> = (0..frames)
        .map(|i| {
            let t = i * period;
            (
                t,
                synthetic::compressed(t, "jpeg", &jpegs[i as usize % jpegs.len()]),
            )
        })
        .collect();
    let cmds: Vec<(u64, Vec<u8>)> = (0..frames * 5 / 3 + 1)
        .map(|i| {
            let t = i * 20_000_000;
            (t, synthetic::ackermann(t, 0.1, 5.0, false))
        })
        .collect();
    synthetic::write_bag(
        &bag,
        &[
            (
                "/camera/image/compressed",
                "sensor_msgs/msg/CompressedImage",
                cam,
            ),
            (
                "/ackermann_cmd",
                "ackermann_msgs/msg/AckermannDriveStamped",
                cmds,
            ),
        ],
    );
    let bag_bytes = std::fs::metadata(&bag).expect("bag").len();
    let out = dir.path().join("frames.parquet");
    let mut o = ImportOptions::new(vec![bag], out.clone());
    o.image_topic = Some("/camera/image/compressed".into());
    let mut secs = Vec::new();
    for _ in 0..repeats.max(1) {
        let _ = std::fs::remove_file(&out);
        let t0 = Instant::now();
        let sum = import(&o).expect("import");
        secs.push(t0.elapsed().as_secs_f64());
        assert_eq!(sum.frames, frames);
    }
    secs.sort_by(f64::total_cmp);
    let best = secs[0];
    let median = secs[secs.len() / 2];
    println!(
        "{}",
        serde_json::json!({
            "bench": "import ros2: 640x480 jpeg -> 66x200 rgb",
            "frames": frames,
            "bag_bytes": bag_bytes,
            "jpeg_bytes_mean": jpegs.iter().map(|j| j.len()).sum::<usize>() / jpegs.len(),
            "threads": rayon::current_num_threads(),
            "repeats": secs.len(),
            "best_s": best,
            "median_s": median,
            "frames_per_s_best": frames as f64 / best,
            "frames_per_s_median": frames as f64 / median,
        })
    );
}
