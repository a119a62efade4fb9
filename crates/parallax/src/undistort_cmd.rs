//! `parallax undistort OUT -o DIR`: undistorted images and a PINHOLE COLMAP model of
//! a reconstruction, for tools that take only pinhole cameras (most NeRF and
//! Gaussian-splatting trainers). The layout is COLMAP's `image_undistorter`'s:
//! `DIR/images/NAME` and `DIR/sparse/{cameras,images,points3D}.{txt,bin}`.

use anyhow::{bail, Context, Result};
use clap::Args;
use parallax_geometry::undistort::{undistort_pixel, undistorted_pinhole, UndistortionMap};
use parallax_geometry::Camera;
use parallax_io::colmap::{self, ColmapModel};
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct UndistortArgs {
    /// Output folder of `parallax reconstruct` (its sparse/N model and summary.json).
    pub reconstruction: PathBuf,
    /// Folder to write: images/ (undistorted photos) and sparse/ (PINHOLE model).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Which model of the reconstruction (sparse/N).
    #[arg(long, default_value_t = 0)]
    pub model: usize,
    /// Folder of the original photos (default: the one summary.json names).
    #[arg(long)]
    pub image_dir: Option<PathBuf>,
    /// JPEG quality of undistorted JPEG photos (PNG and other inputs are written as PNG).
    #[arg(long, default_value_t = 95)]
    pub jpeg_quality: u8,
}

pub fn run(a: UndistortArgs) -> Result<()> {
    let (model_dir, model, image_dir) =
        read_reconstruction(&a.reconstruction, a.model, a.image_dir.as_deref())?;
    let t = std::time::Instant::now();
    // One pinhole camera and one resampling map per camera.
    let mut pinholes: HashMap<u32, (Camera, Camera, UndistortionMap)> = HashMap::new();
    for (id, cam) in &model.cameras {
        let pin = undistorted_pinhole(cam).with_context(|| {
            format!(
                "camera {id} ({}) of {}",
                cam.model.name(),
                model_dir.display()
            )
        })?;
        let map = UndistortionMap::new(cam, &pin);
        pinholes.insert(*id, (cam.clone(), pin, map));
    }
    let images_out = a.output.join("images");
    std::fs::create_dir_all(&images_out)
        .with_context(|| format!("cannot create {}", images_out.display()))?;
    let pb = crate::db_cmds::bar(model.images.len() as u64, "undistort");
    let results: Vec<Result<()>> = model
        .images
        .par_iter()
        .map(|im| {
            let (_, pin, map) = &pinholes[&im.camera_id];
            let src_path = image_dir.join(&im.name);
            let src = load_photo(&src_path, pin)?;
            let data = map.remap(src.width, src.height, &src.data);
            let out = parallax_io::RgbImage {
                width: map.width,
                height: map.height,
                data,
            };
            write_image(&images_out.join(&im.name), &out, a.jpeg_quality)?;
            pb.inc(1);
            Ok(())
        })
        .collect();
    pb.finish_and_clear();
    for r in results {
        r?;
    }
    let undistorted = undistort_model(&model, &pinholes);
    let sparse = a.output.join("sparse");
    colmap::write_text(&sparse, &undistorted)
        .with_context(|| format!("cannot write {}", sparse.display()))?;
    colmap::write_binary(&sparse, &undistorted)
        .with_context(|| format!("cannot write {}", sparse.display()))?;
    let cams: Vec<String> = model
        .cameras
        .iter()
        .map(|(id, c)| {
            let p = &pinholes[id].1;
            format!(
                "camera {id}: {} -> PINHOLE {:.2},{:.2},{:.2},{:.2}",
                c.model.name(),
                p.fx(),
                p.fy(),
                p.principal_point().x,
                p.principal_point().y
            )
        })
        .collect();
    println!(
        "undistort: {} images and a PINHOLE model in {} ({}); {:.1} s",
        model.images.len(),
        a.output.display(),
        crate::report_cmd::join_cameras(cams, "sparse/cameras.txt").unwrap_or_default(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The model `sparse/N` of a reconstruction's output folder and its photos'
/// folder (`image_dir`, or the one its summary.json names), each checked with a
/// clear error: `(model folder, model, photo folder)`.
pub fn read_reconstruction(
    reconstruction: &Path,
    model: usize,
    image_dir: Option<&Path>,
) -> Result<(PathBuf, ColmapModel, PathBuf)> {
    let model_dir = reconstruction.join("sparse").join(model.to_string());
    if !model_dir.join("images.txt").is_file() {
        bail!(
            "{}: no model here (no images.txt); run `parallax reconstruct IMAGES -o {}` first",
            model_dir.display(),
            reconstruction.display()
        );
    }
    let m = colmap::read_text(&model_dir)?;
    let image_dir = match image_dir {
        Some(d) => d.to_path_buf(),
        None => {
            let summary = reconstruction.join("summary.json");
            let text = std::fs::read_to_string(&summary).with_context(|| {
                format!(
                    "cannot read {} to find the photos; pass --image-dir",
                    summary.display()
                )
            })?;
            let v: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{}: not valid JSON", summary.display()))?;
            match v["image_dir"].as_str() {
                Some(d) => PathBuf::from(d),
                None => bail!(
                    "{}: no image_dir field; pass --image-dir",
                    summary.display()
                ),
            }
        }
    };
    if !image_dir.is_dir() {
        bail!(
            "{}: the photos' folder does not exist; pass --image-dir",
            image_dir.display()
        );
    }
    Ok((model_dir, m, image_dir))
}

/// A photo of the model, decoded, which must have its camera's size.
pub fn load_photo(path: &Path, camera: &Camera) -> Result<parallax_io::RgbImage> {
    let src = parallax_io::load_rgb(path)?;
    check_photo_size(path, src.width, src.height, camera)?;
    Ok(src)
}

/// An error naming the photo where its size is not its camera's.
pub fn check_photo_size(path: &Path, width: usize, height: usize, camera: &Camera) -> Result<()> {
    if (width, height) != (camera.width as usize, camera.height as usize) {
        bail!(
            "{}: {}x{} pixels, but its camera is {}x{}",
            path.display(),
            width,
            height,
            camera.width,
            camera.height
        );
    }
    Ok(())
}

/// The model with every camera replaced by its pinhole camera and every keypoint
/// moved to where the undistorted image shows it.
fn undistort_model(
    model: &ColmapModel,
    pinholes: &HashMap<u32, (Camera, Camera, UndistortionMap)>,
) -> ColmapModel {
    let mut images = Vec::with_capacity(model.images.len());
    for im in &model.images {
        let (cam, pin, _) = &pinholes[&im.camera_id];
        let points2d = im
            .points2d
            .iter()
            .map(|(p, id)| {
                // A keypoint the distortion model cannot invert stays put (it can only
                // be an unobserved one: observed ones were unprojected by the mapper).
                let q = undistort_pixel(cam, pin, p).unwrap_or(*p);
                (q, *id)
            })
            .collect();
        images.push(colmap::ColmapImage {
            id: im.id,
            camera_id: im.camera_id,
            name: im.name.clone(),
            cam_from_world: im.cam_from_world,
            points2d,
        });
    }
    ColmapModel {
        cameras: model
            .cameras
            .iter()
            .map(|(id, _)| (*id, pinholes[id].1.clone()))
            .collect(),
        images,
        points: model.points.clone(),
    }
}

/// Writes the image in the format its name says, atomically (names are kept so that
/// the model's image names stay valid), into an existing folder.
fn write_image(path: &Path, img: &parallax_io::RgbImage, quality: u8) -> Result<()> {
    let bytes = img.encode_for(path, quality)?;
    // Images from subfolders keep their folders.
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    parallax_io::write_atomic(path, &bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}
