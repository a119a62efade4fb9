//! EXIF fields that give a focal-length prior: make, model, focal length and its
//! 35 mm equivalent.

use std::path::Path;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExifInfo {
    pub make: Option<String>,
    pub model: Option<String>,
    pub focal_length_mm: Option<f64>,
    pub focal_length_35mm: Option<f64>,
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
    let ex = exif::Reader::new().read_from_container(&mut reader).ok()?;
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
    let info = ExifInfo {
        make: text(exif::Tag::Make).filter(|s| !s.is_empty()),
        model: text(exif::Tag::Model).filter(|s| !s.is_empty()),
        focal_length_mm: num(exif::Tag::FocalLength).filter(|v| *v > 0.0),
        focal_length_35mm: num(exif::Tag::FocalLengthIn35mmFilm).filter(|v| *v > 0.0),
    };
    (!info.is_empty()).then_some(info)
}
