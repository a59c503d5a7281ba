//! Writes the example bundle and each of its damaged variants into a folder: the seed corpus of
//! the cargo-fuzz target (`make fuzz`). Usage: `cargo run -p plumb-bundle --example write_fuzz_corpus -- DIR`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: write_fuzz_corpus DIR")?);
    std::fs::create_dir_all(&dir)?;
    let valid_path = plumb_bundle::example::write_example(&dir.join("example.plumb"))?;
    let valid = std::fs::read(valid_path)?;
    for (label, bytes) in plumb_bundle::example::damaged_variants(&valid) {
        std::fs::write(dir.join(format!("{label}.plumb")), bytes)?;
    }
    Ok(())
}
