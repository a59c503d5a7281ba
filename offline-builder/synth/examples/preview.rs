//! Writes a contact sheet of a generated run for eyeballing: colour on the left, depth
//! (grey, black = invalid) on the right, one frame per row.
//!
//! `cargo run -p plumb-synth --example preview -- DIR/mapping OUT.png [every_nth]`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        return Err("usage: preview RUN_DIR OUT.png [every_nth]".into());
    }
    let ds = plumb_dataset::Dataset::open(&args[1])?;
    let every: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(25);
    let frames: Vec<_> = ds.frames().iter().step_by(every.max(1)).take(8).collect();
    let (w, h) = (ds.color_camera().width, ds.color_camera().height);
    let mut sheet = image::RgbImage::new(2 * w, h * frames.len() as u32);
    for (row, f) in frames.iter().enumerate() {
        let c = ds.load_color(f)?;
        image::imageops::overlay(&mut sheet, &c, 0, (row as u32 * h) as i64);
        if let Some(d) = ds.load_depth_m(f)? {
            for y in 0..h {
                for x in 0..w {
                    let z = d.metres[(y * w + x) as usize];
                    let v = if z > 0.0 { (255.0 * (1.0 - z / 10.0)).clamp(20.0, 255.0) as u8 } else { 0 };
                    sheet.put_pixel(w + x, row as u32 * h + y, image::Rgb([v, v, v]));
                }
            }
        }
    }
    sheet.save(&args[2])?;
    Ok(())
}
