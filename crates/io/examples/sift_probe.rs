fn main() {
    let args: Vec<String> = std::env::args().collect();
    let img = parallax_io::load_gray(std::path::Path::new(&args[1])).unwrap();
    let t = std::time::Instant::now();
    let f = parallax_features::extract_sift(&img, &parallax_features::SiftOptions::default());
    println!(
        "{}x{} sift {:?} -> {} features",
        img.width,
        img.height,
        t.elapsed(),
        f.len()
    );
}
