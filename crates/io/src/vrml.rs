//! VRML97 (`.wrl`) export of a textured planar model: each plane a textured
//! `IndexedFaceSet`, 3D lines an `IndexedLineSet`, the points a coloured
//! `PointSet`, each camera a `Viewpoint`,
//! as the seeds' "VHS to VRML" system writes its models (Fitzgibbon & Zisserman
//! 1998, §7). VRML viewers, Blender, MeshLab and FreeCAD read it.

use std::fmt::Write;
use std::path::Path;

/// A textured triangle mesh (a plane's cells). Vertices in the model's world
/// frame; texture coordinates in VRML's convention (`t` up from the image's
/// bottom row), one per vertex.
pub struct VrmlFace<'a> {
    pub name: &'a str,
    pub vertices: &'a [[f64; 3]],
    pub texcoords: &'a [[f64; 2]],
    pub triangles: &'a [[u32; 3]],
    /// The texture image, relative to the `.wrl` file.
    pub texture_url: &'a str,
}

/// A camera as a viewpoint: its centre, the rotation (axis, angle) that takes
/// VRML's viewing frame (looking down `-z`, `y` up) to the world, its smaller
/// field of view (radians) and a name.
pub struct VrmlViewpoint {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    pub field_of_view: f64,
    pub description: String,
}

/// What goes into the file. The model's world is COLMAP's (y down); a root
/// `Transform` turns it upright (180° about x) for VRML's y-up, as the glTF export
/// does.
pub struct VrmlScene<'a> {
    pub faces: &'a [VrmlFace<'a>],
    pub points: &'a [[f32; 3]],
    pub colors: &'a [[u8; 3]],
    pub viewpoints: &'a [VrmlViewpoint],
    /// 3D line segments, drawn as an `IndexedLineSet` in `line_color`.
    pub lines: &'a [[[f64; 3]; 2]],
    pub line_color: [f64; 3],
}

/// A name safe inside a VRML string (no quotes, backslashes or line breaks).
fn vrml_string(s: &str) -> String {
    s.chars()
        .map(|c| match c {
            '"' | '\\' | '\n' | '\r' => '_',
            c => c,
        })
        .collect()
}

/// The scene as VRML97 text.
pub fn vrml_text(scene: &VrmlScene) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "#VRML V2.0 utf8");
    let _ = writeln!(
        o,
        "# Written by Parallax: planes of a reconstruction, textured from its photos"
    );
    let _ = writeln!(o, "WorldInfo {{ title \"parallax planar model\" }}");
    let _ = writeln!(o, "NavigationInfo {{ type [ \"EXAMINE\", \"ANY\" ] }}");
    let _ = writeln!(o, "Transform {{");
    let _ = writeln!(o, "  rotation 1 0 0 3.141592653589793");
    let _ = writeln!(o, "  children [");
    for v in scene.viewpoints {
        let [x, y, z] = v.position;
        let [ax, ay, az, a] = v.orientation;
        let _ = writeln!(
            o,
            "    Viewpoint {{ position {x} {y} {z} orientation {ax} {ay} {az} {a} fieldOfView {} description \"{}\" }}",
            v.field_of_view,
            vrml_string(&v.description)
        );
    }
    for f in scene.faces {
        let n = f.vertices.len();
        let ok = n >= 3
            && f.texcoords.len() == n
            && !f.triangles.is_empty()
            && f.triangles.iter().flatten().all(|&i| (i as usize) < n);
        if !ok {
            continue;
        }
        let _ = writeln!(o, "    DEF {} Shape {{", def_name(f.name));
        let _ = writeln!(
            o,
            "      appearance Appearance {{ texture ImageTexture {{ url \"{}\" repeatS FALSE repeatT FALSE }} }}",
            vrml_string(f.texture_url)
        );
        let _ = writeln!(o, "      geometry IndexedFaceSet {{");
        let _ = writeln!(o, "        solid FALSE");
        let _ = write!(o, "        coord Coordinate {{ point [");
        for (k, c) in f.vertices.iter().enumerate() {
            let sep = if k == 0 { " " } else { ", " };
            let _ = write!(o, "{sep}{} {} {}", c[0], c[1], c[2]);
        }
        let _ = writeln!(o, " ] }}");
        let faces: Vec<String> = f
            .triangles
            .iter()
            .map(|t| format!("{} {} {} -1", t[0], t[1], t[2]))
            .collect();
        let _ = writeln!(o, "        coordIndex [ {} ]", faces.join(" "));
        let _ = write!(o, "        texCoord TextureCoordinate {{ point [");
        for (k, t) in f.texcoords.iter().enumerate() {
            let sep = if k == 0 { " " } else { ", " };
            let _ = write!(o, "{sep}{} {}", t[0], t[1]);
        }
        let _ = writeln!(o, " ] }}");
        let _ = writeln!(o, "        texCoordIndex [ {} ]", faces.join(" "));
        let _ = writeln!(o, "      }}");
        let _ = writeln!(o, "    }}");
    }
    let pts: Vec<([f32; 3], [u8; 3])> = scene
        .points
        .iter()
        .zip(scene.colors)
        .filter(|(p, _)| p.iter().all(|v| v.is_finite()))
        .map(|(p, c)| (*p, *c))
        .collect();
    if !pts.is_empty() {
        let _ = writeln!(o, "    DEF points Shape {{");
        let _ = writeln!(o, "      geometry PointSet {{");
        let _ = write!(o, "        coord Coordinate {{ point [");
        for (k, (p, _)) in pts.iter().enumerate() {
            let sep = if k == 0 { " " } else { ", " };
            let _ = write!(o, "{sep}{} {} {}", p[0], p[1], p[2]);
        }
        let _ = writeln!(o, " ] }}");
        let _ = write!(o, "        color Color {{ color [");
        for (k, (_, c)) in pts.iter().enumerate() {
            let sep = if k == 0 { " " } else { ", " };
            let f = |v: u8| (v as f64 / 255.0 * 1000.0).round() / 1000.0;
            let _ = write!(o, "{sep}{} {} {}", f(c[0]), f(c[1]), f(c[2]));
        }
        let _ = writeln!(o, " ] }}");
        let _ = writeln!(o, "      }}");
        let _ = writeln!(o, "    }}");
    }
    let lines: Vec<&[[f64; 3]; 2]> = scene
        .lines
        .iter()
        .filter(|l| l.iter().flatten().all(|v| v.is_finite()))
        .collect();
    if !lines.is_empty() {
        let [r, g, b] = scene.line_color;
        let _ = writeln!(o, "    DEF lines Shape {{");
        let _ = writeln!(
            o,
            "      appearance Appearance {{ material Material {{ emissiveColor {r} {g} {b} diffuseColor 0 0 0 }} }}"
        );
        let _ = writeln!(o, "      geometry IndexedLineSet {{");
        let _ = write!(o, "        coord Coordinate {{ point [");
        for (k, l) in lines.iter().enumerate() {
            let sep = if k == 0 { " " } else { ", " };
            let _ = write!(
                o,
                "{sep}{} {} {}, {} {} {}",
                l[0][0], l[0][1], l[0][2], l[1][0], l[1][1], l[1][2]
            );
        }
        let _ = writeln!(o, " ] }}");
        let idx: Vec<String> = (0..lines.len())
            .map(|k| format!("{} {} -1", 2 * k, 2 * k + 1))
            .collect();
        let _ = writeln!(o, "        coordIndex [ {} ]", idx.join(" "));
        let _ = writeln!(o, "      }}");
        let _ = writeln!(o, "    }}");
    }
    let _ = writeln!(o, "  ]");
    let _ = writeln!(o, "}}");
    o
}

/// A VRML node name: letters, digits and underscores, not starting with a digit.
fn def_name(s: &str) -> String {
    let mut n: String = s
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if n.is_empty() || n.starts_with(|c: char| c.is_ascii_digit()) {
        n.insert(0, '_');
    }
    n
}

/// Writes the scene to `path` atomically.
pub fn write_vrml(path: &Path, scene: &VrmlScene) -> std::io::Result<()> {
    crate::write_atomic(path, vrml_text(scene).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_points_and_viewpoints_are_written() {
        let corners = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]];
        let tc = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
        let faces = [
            VrmlFace {
                name: "plane 0",
                vertices: &corners,
                texcoords: &tc,
                triangles: &[[0, 1, 2]],
                texture_url: "textures/plane_000.jpg",
            },
            // An index out of range: left out.
            VrmlFace {
                name: "bad",
                vertices: &corners,
                texcoords: &tc,
                triangles: &[[0, 1, 3]],
                texture_url: "x.jpg",
            },
        ];
        let vp = [VrmlViewpoint {
            position: [0.0, 0.0, -5.0],
            orientation: [1.0, 0.0, 0.0, std::f64::consts::PI],
            field_of_view: 0.8,
            description: "a \"b\".jpg".into(),
        }];
        let text = vrml_text(&VrmlScene {
            faces: &faces,
            points: &[[1.0, 2.0, 3.0], [f32::NAN, 0.0, 0.0]],
            colors: &[[255, 0, 0], [0, 0, 0]],
            viewpoints: &vp,
            lines: &[
                [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
                [[f64::NAN, 0.0, 0.0], [0.0; 3]],
            ],
            line_color: [0.0, 0.0, 1.0],
        });
        assert!(text.starts_with("#VRML V2.0 utf8\n"));
        assert_eq!(text.matches("IndexedFaceSet").count(), 1);
        assert!(text.contains("DEF plane_0 Shape"));
        assert!(text.contains("url \"textures/plane_000.jpg\""));
        assert!(text.contains("coordIndex [ 0 1 2 -1 ]"));
        assert!(text.contains("description \"a _b_.jpg\""));
        // One finite point, its colour in [0, 1].
        assert!(text.contains("point [ 1 2 3 ]"));
        assert!(text.contains("color [ 1 0 0 ]"));
        // One finite line.
        assert!(text.contains("IndexedLineSet"));
        assert!(text.contains("coordIndex [ 0 1 -1 ]"));
        // Braces and brackets balance.
        let count = |c: char| text.chars().filter(|&x| x == c).count();
        assert_eq!(count('{'), count('}'));
        assert_eq!(count('['), count(']'));
    }
}
