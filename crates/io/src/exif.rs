//! EXIF fields that give a focal-length prior: make, model, focal length, its 35 mm
//! equivalent and the focal-plane resolution (the sensor's width).

use std::path::Path;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExifInfo {
    pub make: Option<String>,
    pub model: Option<String>,
    pub focal_length_mm: Option<f64>,
    pub focal_length_35mm: Option<f64>,
    /// The width of the focal plane along the image's x axis (mm), from
    /// `FocalPlaneXResolution` and its unit over `PixelXDimension` (else the image's
    /// width): the sensor width that many cameras without a 35 mm equivalent give.
    pub focal_plane_width_mm: Option<f64>,
}

impl ExifInfo {
    pub fn is_empty(&self) -> bool {
        *self == ExifInfo::default()
    }
}

/// Reads the EXIF block of an image file; `None` when it has none.
pub fn read_exif(path: &Path) -> Option<ExifInfo> {
    let file = std::fs::File::open(path).ok()?;
    let mut reader = std::io::BufReader::new(file);
    // Damaged blocks (a truncated IFD, a bad offset: some editors write them) give
    // what they hold rather than nothing.
    let ex = exif::Reader::new()
        .continue_on_error(true)
        .read_from_container(&mut reader)
        .or_else(|e| e.distill_partial_result(|_| {}))
        .ok()?;
    let text = |tag| {
        ex.get_field(tag, exif::In::PRIMARY).map(|f| {
            f.display_value()
                .to_string()
                .trim_matches('"')
                .trim()
                .to_string()
        })
    };
    let num = |tag| {
        ex.get_field(tag, exif::In::PRIMARY)
            .and_then(|f| match &f.value {
                exif::Value::Rational(v) if !v.is_empty() => Some(v[0].to_f64()),
                exif::Value::Short(v) if !v.is_empty() => Some(v[0] as f64),
                exif::Value::Long(v) if !v.is_empty() => Some(v[0] as f64),
                _ => None,
            })
    };
    // Millimetres per FocalPlaneResolutionUnit: 2 inch (the default), 3 cm, and the
    // 4 mm and 5 µm that some writers use.
    let unit_mm = match num(exif::Tag::FocalPlaneResolutionUnit).map(|u| u as u32) {
        None | Some(2) => Some(25.4),
        Some(3) => Some(10.0),
        Some(4) => Some(1.0),
        Some(5) => Some(0.001),
        _ => None,
    };
    let focal_plane_width_mm = num(exif::Tag::FocalPlaneXResolution)
        .filter(|r| *r > 0.0)
        .zip(unit_mm)
        .and_then(|(per_unit, unit_mm)| {
            let width = num(exif::Tag::PixelXDimension)
                .filter(|w| *w > 0.0)
                .or_else(|| crate::images::image_size(path).map(|(w, _)| w as f64))?;
            Some(width / per_unit * unit_mm)
        })
        .filter(|w| (1.0..=100.0).contains(w));
    let info = ExifInfo {
        make: text(exif::Tag::Make).filter(|s| !s.is_empty()),
        model: text(exif::Tag::Model).filter(|s| !s.is_empty()),
        focal_length_mm: num(exif::Tag::FocalLength).filter(|v| *v > 0.0),
        focal_length_35mm: num(exif::Tag::FocalLengthIn35mmFilm).filter(|v| *v > 0.0),
        focal_plane_width_mm,
    };
    (!info.is_empty()).then_some(info)
}

/// Sensor widths (mm, the longer side) of common cameras by make and model
/// substring, for focal lengths given in millimetres without a 35 mm equivalent.
/// The longest model substring that matches wins, so that "eos r50" (APS-C) is not
/// taken for "eos r5" (full frame). A small table: what it lacks falls back to the
/// focal-plane resolution and other priors, never to a failure.
const SENSOR_WIDTHS_MM: &[(&str, &str, f64)] = &[
    ("canon", "eos 5d", 36.0),
    ("canon", "eos 6d", 35.8),
    ("canon", "eos r5", 36.0),
    ("canon", "eos r6", 35.9),
    ("canon", "eos r7", 22.3),
    ("canon", "eos r10", 22.3),
    ("canon", "eos r50", 22.3),
    ("canon", "eos r100", 22.3),
    ("canon", "eos r", 36.0),
    ("canon", "eos 1d", 36.0),
    ("canon", "eos 7d", 22.3),
    ("canon", "eos 90d", 22.3),
    ("canon", "eos 80d", 22.3),
    ("canon", "rebel", 22.3),
    ("canon", "eos 2000d", 22.3),
    ("canon", "powershot g7 x", 13.2),
    ("nikon", "d850", 35.9),
    ("nikon", "d810", 35.9),
    ("nikon", "d750", 35.9),
    ("nikon", "z 6", 35.9),
    ("nikon", "z 7", 35.9),
    ("nikon", "d7500", 23.5),
    ("nikon", "d5600", 23.5),
    ("nikon", "d3500", 23.5),
    ("sony", "ilce-7", 35.8),
    ("sony", "ilce-6", 23.5),
    ("sony", "dsc-rx100", 13.2),
    ("fujifilm", "x-t", 23.5),
    ("olympus", "e-m", 17.3),
    ("panasonic", "dmc-gh", 17.3),
    ("panasonic", "dc-gh", 17.3),
    ("dji", "fc6310", 13.2),
    ("dji", "fc330", 6.17),
    ("dji", "fc220", 6.17),
    ("gopro", "hero", 6.17),
];

/// The sensor width in mm of a camera from the built-in table, if listed.
pub fn sensor_width_mm(make: &str, model: &str) -> Option<f64> {
    let (make, model) = (make.to_ascii_lowercase(), model.to_ascii_lowercase());
    SENSOR_WIDTHS_MM
        .iter()
        .filter(|(mk, md, _)| make.contains(mk) && model.contains(md))
        .max_by_key(|(_, md, _)| md.len())
        .map(|e| e.2)
}

/// Where a focal-length prior came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FocalSource {
    /// EXIF `FocalLengthIn35mmFilm` (scaled by the image diagonal).
    Exif35mm,
    /// EXIF `FocalLength` with the sensor width from the built-in table.
    ExifSensorTable,
    /// EXIF `FocalLength` with the sensor width from `FocalPlaneXResolution`.
    ExifFocalPlane,
}

impl FocalSource {
    pub fn name(self) -> &'static str {
        match self {
            FocalSource::Exif35mm => "exif_35mm_equivalent",
            FocalSource::ExifSensorTable => "exif_focal_and_sensor_table",
            FocalSource::ExifFocalPlane => "exif_focal_and_focal_plane_resolution",
        }
    }
}

/// Focal length in pixels for an image of `width` × `height` from its EXIF, if it
/// gives one. The 35 mm equivalent is defined by the diagonal (43.27 mm).
pub fn focal_prior_px(exif: &ExifInfo, width: usize, height: usize) -> Option<(f64, FocalSource)> {
    let (w, h) = (width as f64, height as f64);
    if let Some(f35) = exif.focal_length_35mm.filter(|f| (5.0..2000.0).contains(f)) {
        return Some((
            f35 * (w * w + h * h).sqrt() / 43.2666,
            FocalSource::Exif35mm,
        ));
    }
    let f = exif.focal_length_mm.filter(|f| (0.5..2000.0).contains(f))?;
    let listed = exif
        .make
        .as_deref()
        .zip(exif.model.as_deref())
        .and_then(|(make, model)| sensor_width_mm(make, model));
    if let Some(sw) = listed {
        return Some((f * w.max(h) / sw, FocalSource::ExifSensorTable));
    }
    let plane = exif.focal_plane_width_mm?;
    Some((f * w / plane, FocalSource::ExifFocalPlane))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn focal_priors() {
        let mut e = ExifInfo {
            make: Some("Canon".into()),
            model: Some("Canon EOS 5D Mark III".into()),
            focal_length_mm: Some(24.0),
            focal_length_35mm: None,
            focal_plane_width_mm: None,
        };
        let (f, s) = focal_prior_px(&e, 5760, 3840).unwrap();
        assert_eq!(s, FocalSource::ExifSensorTable);
        assert!((f - 24.0 * 5760.0 / 36.0).abs() < 1e-9);
        // The 35 mm equivalent wins; for a 3:2 frame it is f35 * width / 36.
        e.focal_length_35mm = Some(28.0);
        let (f, s) = focal_prior_px(&e, 6000, 4000).unwrap();
        assert_eq!(s, FocalSource::Exif35mm);
        assert!((f / (28.0 * 6000.0 / 36.0) - 1.0).abs() < 1e-3, "{f}");
        // Unknown camera, no 35 mm value: no prior.
        let mut e = ExifInfo {
            make: Some("Acme".into()),
            model: Some("X1".into()),
            focal_length_mm: Some(4.2),
            focal_length_35mm: None,
            focal_plane_width_mm: None,
        };
        assert!(focal_prior_px(&e, 4000, 3000).is_none());
        assert!(focal_prior_px(&ExifInfo::default(), 4000, 3000).is_none());
        // ... unless its focal plane's resolution gives the sensor width.
        e.focal_plane_width_mm = Some(6.4);
        let (f, s) = focal_prior_px(&e, 4000, 3000).unwrap();
        assert_eq!(s, FocalSource::ExifFocalPlane);
        assert!((f - 4.2 * 4000.0 / 6.4).abs() < 1e-9, "{f}");
    }

    /// The most specific model in the table wins: APS-C bodies whose names extend a
    /// full-frame one's are not given its sensor.
    #[test]
    fn sensor_table_prefers_the_longest_match() {
        assert_eq!(sensor_width_mm("Canon", "Canon EOS R5"), Some(36.0));
        assert_eq!(sensor_width_mm("Canon", "Canon EOS R50"), Some(22.3));
        assert_eq!(sensor_width_mm("Canon", "Canon EOS R7"), Some(22.3));
        assert_eq!(sensor_width_mm("Canon", "Canon EOS R"), Some(36.0));
        assert_eq!(
            sensor_width_mm("NIKON CORPORATION", "NIKON D750"),
            Some(35.9)
        );
        assert_eq!(
            sensor_width_mm("NIKON CORPORATION", "NIKON D7500"),
            Some(23.5)
        );
        assert_eq!(sensor_width_mm("Acme", "EOS R5"), None);
    }

    /// An APP1 segment whose EXIF IFD lacks its next-IFD offset (truncated, as
    /// some writers leave it): Make "Acme", Model "Phone 1",
    /// FocalLengthIn35mmFilm 24.
    const TRUNCATED_APP1: [u8; 87] = [
        0xff, 0xe1, 0x00, 0x55, 0x45, 0x78, 0x69, 0x66, 0x00, 0x00, 0x4d, 0x4d, 0x00, 0x2a, 0x00,
        0x00, 0x00, 0x08, 0x00, 0x03, 0x01, 0x0f, 0x00, 0x02, 0x00, 0x00, 0x00, 0x05, 0x00, 0x00,
        0x00, 0x32, 0x01, 0x10, 0x00, 0x02, 0x00, 0x00, 0x00, 0x08, 0x00, 0x00, 0x00, 0x37, 0x87,
        0x69, 0x00, 0x04, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x3f, 0x00, 0x00, 0x00, 0x00,
        0x41, 0x63, 0x6d, 0x65, 0x00, 0x50, 0x68, 0x6f, 0x6e, 0x65, 0x20, 0x31, 0x00, 0x00, 0x01,
        0xa4, 0x05, 0x00, 0x03, 0x00, 0x00, 0x00, 0x01, 0x00, 0x18, 0x00, 0x00,
    ];

    /// An APP1 segment (written by piexif) of a camera the table does not list: Make
    /// "Acme", Model "Cam 2", FocalLength 24 mm, FocalPlaneXResolution 6485.106 per
    /// inch (unit 2) over PixelXDimension 6000: a 23.5 mm wide sensor.
    const FOCAL_PLANE_APP1: [u8; 137] = [
        0xff, 0xe1, 0x00, 0x87, 0x45, 0x78, 0x69, 0x66, 0x00, 0x00, 0x4d, 0x4d, 0x00, 0x2a, 0x00,
        0x00, 0x00, 0x08, 0x00, 0x03, 0x01, 0x0f, 0x00, 0x02, 0x00, 0x00, 0x00, 0x05, 0x00, 0x00,
        0x00, 0x32, 0x01, 0x10, 0x00, 0x02, 0x00, 0x00, 0x00, 0x06, 0x00, 0x00, 0x00, 0x37, 0x87,
        0x69, 0x00, 0x04, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x3d, 0x00, 0x00, 0x00, 0x00,
        0x41, 0x63, 0x6d, 0x65, 0x00, 0x43, 0x61, 0x6d, 0x20, 0x32, 0x00, 0x00, 0x04, 0x92, 0x0a,
        0x00, 0x05, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x6f, 0xa0, 0x02, 0x00, 0x04, 0x00,
        0x00, 0x00, 0x01, 0x00, 0x00, 0x17, 0x70, 0xa2, 0x0e, 0x00, 0x05, 0x00, 0x00, 0x00, 0x01,
        0x00, 0x00, 0x00, 0x77, 0xa2, 0x10, 0x00, 0x03, 0x00, 0x00, 0x00, 0x01, 0x00, 0x02, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x18, 0x00, 0x00, 0x00, 0x01, 0x00, 0x62, 0xf4, 0x72, 0x00, 0x00,
        0x03, 0xe8,
    ];

    /// The sensor width comes from the focal plane's resolution where the table
    /// lacks the camera, and gives the prior for an image of any stored size.
    #[test]
    fn focal_plane_resolution_gives_the_sensor_width() {
        let tmp = tempfile::tempdir().unwrap();
        let path = jpeg_with(&FOCAL_PLANE_APP1, tmp.path(), "plane.jpg");
        let e = read_exif(&path).unwrap();
        assert_eq!(e.model.as_deref(), Some("Cam 2"));
        assert_eq!(e.focal_length_mm, Some(24.0));
        let plane = e.focal_plane_width_mm.unwrap();
        assert!((plane - 23.5).abs() < 1e-5, "{plane}");
        let (f, s) = focal_prior_px(&e, 6000, 4000).unwrap();
        assert_eq!(s, FocalSource::ExifFocalPlane);
        assert!((f - 24.0 * 6000.0 / 23.5).abs() < 1e-3, "{f}");
        // A copy resized to 1500 px wide (its EXIF kept) scales with it.
        let (f, _) = focal_prior_px(&e, 1500, 1000).unwrap();
        assert!((f - 24.0 * 1500.0 / 23.5).abs() < 1e-3, "{f}");
    }

    /// A small JPEG with `app1` spliced in after its start-of-image marker.
    fn jpeg_with(app1: &[u8], dir: &Path, name: &str) -> std::path::PathBuf {
        let mut jpeg = std::io::Cursor::new(Vec::new());
        image::DynamicImage::new_rgb8(16, 16)
            .write_to(&mut jpeg, image::ImageFormat::Jpeg)
            .unwrap();
        let jpeg = jpeg.into_inner();
        let mut bytes = jpeg[..2].to_vec();
        bytes.extend_from_slice(app1);
        bytes.extend_from_slice(&jpeg[2..]);
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn damaged_exif_still_gives_what_it_holds() {
        let tmp = tempfile::tempdir().unwrap();
        let expected = ExifInfo {
            make: Some("Acme".into()),
            model: Some("Phone 1".into()),
            focal_length_mm: None,
            focal_length_35mm: Some(24.0),
            focal_plane_width_mm: None,
        };
        let broken = jpeg_with(&TRUNCATED_APP1, tmp.path(), "broken.jpg");
        assert_eq!(read_exif(&broken), Some(expected.clone()));
        // The same block mended (its next-IFD offset added, the length 4 more).
        let mut mended = TRUNCATED_APP1.to_vec();
        mended[3] += 4;
        mended.extend_from_slice(&[0, 0, 0, 0]);
        let good = jpeg_with(&mended, tmp.path(), "good.jpg");
        assert_eq!(read_exif(&good), Some(expected));
        // No EXIF at all.
        let none = jpeg_with(&[], tmp.path(), "none.jpg");
        assert_eq!(read_exif(&none), None);
    }
}
