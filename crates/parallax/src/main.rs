//! `parallax`: structure from motion from the command line.

mod bundle_cmd;
mod calibrate_cmd;
mod db_cmds;
mod demo_cmd;
mod extract;
mod geometry_cmd;
mod planes_cmd;
mod reconstruct_cmd;
mod report_cmd;
mod textio;
mod two_view_cmd;
mod undistort_cmd;
mod video;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// mimalloc keeps freed pages for reuse: the large per-octave image buffers of
/// feature extraction otherwise go back to the kernel on every free (glibc's mmap
/// threshold), costing page faults, zeroing and TLB shootdowns (measured: 17 % of
/// extraction time).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "parallax",
    version,
    about = "Structure from motion: camera poses, intrinsics and 3D points from photographs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Robust two-view and absolute-pose geometry from correspondence files.
    Geometry {
        #[command(subcommand)]
        command: geometry_cmd::GeometryCommand,
    },
    /// Features, matches, verified geometry and relative pose of two photos.
    TwoView(two_view_cmd::TwoViewArgs),
    /// Extract SIFT features of a folder of images into the database (resumable).
    Features(db_cmds::FeaturesArgs),
    /// Match and verify image pairs of the database (resumable).
    Match(db_cmds::MatchArgs),
    /// Solve a Bundle Adjustment in the Large problem.
    BundleAdjust(bundle_cmd::BundleArgs),
    /// The whole pipeline: a folder of photos in, camera poses and a sparse model out.
    Reconstruct(reconstruct_cmd::ReconstructArgs),
    /// (Re)build the HTML report and the glTF / nerfstudio exports of a reconstruction.
    Report(report_cmd::ReportArgs),
    /// Undistorted photos and a PINHOLE COLMAP model, for tools that take only pinhole cameras.
    Undistort(undistort_cmd::UndistortArgs),
    /// The planes of a reconstruction as a textured model (VRML, glTF), rectified from its photos.
    Planes(planes_cmd::PlanesArgs),
    /// Render a synthetic scene, reconstruct it and check the errors against the truth.
    Demo(demo_cmd::DemoArgs),
    /// Intrinsics and lens distortion from chessboard photos, as an OpenCV calibration file.
    Calibrate(calibrate_cmd::CalibrateArgs),
    /// Corners tracked through the frames of a video, written as 2D tracks (CSV).
    Track(video::TrackArgs),
}

/// `--first-octave`: `auto` (`None`, SIFT's own rule) or an octave index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FirstOctave(pub Option<i32>);

/// Parses a `--first-octave` value: `auto` or an integer from -1 to 3.
pub fn parse_first_octave(s: &str) -> Result<FirstOctave, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(FirstOctave(None));
    }
    match s.parse::<i32>() {
        Ok(o) if (-1..=3).contains(&o) => Ok(FirstOctave(Some(o))),
        _ => Err(format!("'{s}': expected `auto` or an octave from -1 to 3")),
    }
}

/// `--camera`: a calibration file (see `parallax_io::camera_file`: OpenCV or ROS
/// YAML, OpenCV XML, a Kalibr camchain, a COLMAP `cameras.txt`, a 3x3 matrix), one
/// camera of a file holding several as `FILE#NAME` (Kalibr) or `FILE#ID` (COLMAP),
/// or a spec `MODEL:p1,p2,...`.
pub fn parse_camera(s: &str) -> Result<parallax_geometry::Camera, String> {
    let path = std::path::Path::new(s);
    if path.is_file() {
        return parallax_io::camera_file::read_camera_file(path)
            .map(|f| f.camera)
            .map_err(|e| e.to_string());
    }
    // FILE#ENTRY: one camera of a Kalibr camchain or a COLMAP cameras.txt.
    if let Some((file, entry)) = s.rsplit_once('#') {
        let path = std::path::Path::new(file);
        if path.is_file() {
            return parallax_io::camera_file::read_camera_file_entry(path, Some(entry))
                .map(|f| f.camera)
                .map_err(|e| e.to_string());
        }
    }
    let what = if path.is_dir() {
        "a folder, not a file"
    } else {
        "no such file"
    };
    parallax_geometry::Camera::parse_spec(s).map_err(|e| match e {
        parallax_geometry::CameraError::MalformedSpec(_) if !s.contains(':') => format!(
            "'{s}' is neither a calibration file ({what}) nor a spec MODEL:p1,p2,... (e.g. PINHOLE:800,800,320,240)"
        ),
        e => e.to_string(),
    })
}

/// One `--camera` of `reconstruct`: the camera of every image, or with `FOLDER=`
/// the camera of the images in that subfolder of the image folder (the cameras of
/// a rig, each in its own folder).
#[derive(Clone, Debug)]
pub struct GivenCamera {
    /// The subfolder (relative to the image folder, `/`-separated), if any.
    pub folder: Option<String>,
    pub camera: parallax_geometry::Camera,
}

impl GivenCamera {
    /// Whether the image `name` (relative to the image folder) lies in its folder
    /// or below it.
    pub fn covers(&self, name: &str) -> bool {
        self.folder.as_ref().is_none_or(|f| {
            name.strip_prefix(f.as_str())
                .is_some_and(|rest| rest.starts_with('/'))
        })
    }
}

/// `--camera [FOLDER=]CAMERA` (CAMERA as for [`parse_camera`]). A value that is a
/// file as it stands, or whose part before the first `=` holds a `:` (a spec), has
/// no folder.
pub fn parse_given_camera(s: &str) -> Result<GivenCamera, String> {
    let split = s
        .split_once('=')
        .filter(|(folder, _)| !std::path::Path::new(s).is_file() && !folder.contains(':'));
    match split {
        Some((folder, camera)) => {
            // Relative to the image folder, `/`-separated, without `.` or empty parts.
            let folder = (folder.split(['/', '\\']))
                .filter(|part| !part.is_empty() && *part != ".")
                .collect::<Vec<_>>()
                .join("/");
            if folder.is_empty() {
                return Err(format!("'{s}': FOLDER=CAMERA needs a folder name"));
            }
            Ok(GivenCamera {
                camera: parse_camera(camera).map_err(|e| format!("{folder}: {e}"))?,
                folder: Some(folder),
            })
        }
        None => Ok(GivenCamera {
            folder: None,
            camera: parse_camera(s)?,
        }),
    }
}

/// `camera` for each of `images` (name, width, height), scaled where the images are
/// a resized copy of those it was calibrated on; an error names the first image of
/// another aspect ratio.
pub fn given_camera_for<'a>(
    camera: &parallax_geometry::Camera,
    images: impl IntoIterator<Item = (&'a str, usize, usize)>,
) -> anyhow::Result<()> {
    for (name, w, h) in images {
        let c = camera
            .for_image_size(w as u32, h as u32)
            .map_err(|e| anyhow::anyhow!("--camera does not fit {name}: {e}"))?;
        // A camera of unknown size for larger photos puts its axis off the image.
        let pp = c.principal_point();
        if !(0.0..=w as f64).contains(&pp.x) || !(0.0..=h as f64).contains(&pp.y) {
            anyhow::bail!(
                "--camera does not fit {name}: its principal point ({:.1}, {:.1}) lies outside the {w}x{h} image (is it for photos of another size? give a calibration file with the image size, which is then scaled)",
                pp.x,
                pp.y
            );
        }
    }
    Ok(())
}

/// mimalloc's `mi_option_purge_delay` (the same index in its v2 and v3 headers; the
/// Rust binding names no constant for it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn main() -> ExitCode {
    // Never give freed pages back to the kernel while running: feature extraction
    // frees and reallocates hundreds of MB per image, and every purge costs a fresh
    // page fault and zeroing later (measured: up to 4 s of system time on 11 photos).
    // SAFETY: sets a process-wide allocator option before any thread is started.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                e.exit();
            }
            // Keep usage errors to one line: the message without clap's hint lines.
            let text = e.render().to_string();
            eprintln!(
                "{}",
                text.lines().next().unwrap_or("error: invalid arguments")
            );
            return ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::Geometry { command } => geometry_cmd::run(command),
        Command::TwoView(args) => two_view_cmd::run(args),
        Command::Features(args) => db_cmds::features(args),
        Command::Match(args) => db_cmds::matches(args),
        Command::BundleAdjust(args) => bundle_cmd::run(args),
        Command::Reconstruct(args) => reconstruct_cmd::run(args),
        Command::Report(args) => report_cmd::run(args),
        Command::Undistort(args) => undistort_cmd::run(args),
        Command::Planes(args) => planes_cmd::run(args),
        Command::Demo(args) => demo_cmd::run(args),
        Command::Calibrate(args) => calibrate_cmd::run(args),
        Command::Track(args) => video::run_track(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line, naming the problem (anyhow's alternate form joins the causes).
            let msg = format!("{e:#}");
            eprintln!(
                "error: {}",
                msg.split_whitespace().collect::<Vec<_>>().join(" ")
            );
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_octave_values() {
        assert_eq!(parse_first_octave("auto"), Ok(FirstOctave(None)));
        assert_eq!(parse_first_octave("AUTO"), Ok(FirstOctave(None)));
        assert_eq!(parse_first_octave("-1"), Ok(FirstOctave(Some(-1))));
        assert_eq!(parse_first_octave("0"), Ok(FirstOctave(Some(0))));
        assert_eq!(parse_first_octave("3"), Ok(FirstOctave(Some(3))));
        for bad in ["-2", "4", "x", ""] {
            let e = parse_first_octave(bad).unwrap_err();
            assert!(e.contains("octave"), "{bad}: {e}");
        }
    }

    /// A folder is named relative to the image folder however it is written, and
    /// covers the images in it and below it, not those of a folder whose name
    /// merely starts the same.
    #[test]
    fn given_camera_folders() {
        for spelled in ["left", "left/", "./left", "/left/", ".//left", "left\\"] {
            let g = parse_given_camera(&format!("{spelled}=PINHOLE:500,500,320,240")).unwrap();
            assert_eq!(g.folder.as_deref(), Some("left"), "{spelled}");
            assert!(g.covers("left/0001.jpg") && g.covers("left/a/0001.jpg"));
            assert!(!g.covers("leftover/0001.jpg") && !g.covers("0001.jpg"));
        }
        let nested = parse_given_camera("rig/cam0=PINHOLE:500,500,320,240").unwrap();
        assert!(nested.covers("rig/cam0/0001.jpg") && !nested.covers("rig/cam1/0001.jpg"));
        for empty in ["=PINHOLE:500,500,320,240", "./=PINHOLE:500,500,320,240"] {
            let e = parse_given_camera(empty).unwrap_err();
            assert!(e.contains("needs a folder name"), "{e}");
        }
        let plain = parse_given_camera("PINHOLE:500,500,320,240").unwrap();
        assert!(plain.folder.is_none() && plain.covers("any/0001.jpg"));
    }
}
