//! glTF 2.0 binary (`.glb`) export of a sparse model: coloured points and camera
//! frusta as line segments, unlit (`KHR_materials_unlit`), so that any glTF viewer
//! shows the model as the reconstruction sees it.

use std::path::Path;

/// What goes into the file. Coordinates are the model's world frame; the root
/// node turns COLMAP's y-down world upright (180° about x) for glTF's y-up.
pub struct GltfScene<'a> {
    pub points: &'a [[f32; 3]],
    pub colors: &'a [[u8; 3]],
    /// Camera frusta (or any wire geometry) as segments.
    pub lines: &'a [[[f32; 3]; 2]],
    pub line_color: [f32; 3],
}

fn min_max(v: impl Iterator<Item = [f32; 3]>) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in v {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// A float VEC3 POSITION accessor with the bounds glTF requires.
fn position_accessor(view: usize, points: &[[f32; 3]]) -> String {
    let (lo, hi) = min_max(points.iter().copied());
    format!(
        r#"{{"bufferView":{view},"componentType":5126,"count":{},"type":"VEC3","min":{},"max":{}}}"#,
        points.len(),
        json_f32s(&lo),
        json_f32s(&hi)
    )
}

fn json_f32s(v: &[f32]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", items.join(","))
}

/// Encodes the scene as a GLB file in memory.
pub fn glb_bytes(scene: &GltfScene) -> Vec<u8> {
    assert_eq!(scene.points.len(), scene.colors.len());
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new(); // (offset, length, target)
    let mut accessors = Vec::new();
    let mut meshes = Vec::new();
    let mut children = Vec::new();
    let mut nodes = Vec::new();
    let finite = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
    let points: Vec<([f32; 3], [u8; 3])> = scene
        .points
        .iter()
        .zip(scene.colors)
        .filter(|(p, _)| finite(p))
        .map(|(p, c)| (*p, *c))
        .collect();
    let lines: Vec<[f32; 3]> = scene
        .lines
        .iter()
        .filter(|s| finite(&s[0]) && finite(&s[1]))
        .flat_map(|s| [s[0], s[1]])
        .collect();
    if !points.is_empty() {
        let off = bin.len();
        for (p, _) in &points {
            for v in p {
                bin.extend(v.to_le_bytes());
            }
        }
        views.push((off, bin.len() - off));
        let off = bin.len();
        for (_, c) in &points {
            bin.extend([c[0], c[1], c[2], 255]);
        }
        views.push((off, bin.len() - off));
        let pos: Vec<[f32; 3]> = points.iter().map(|(p, _)| *p).collect();
        accessors.push(position_accessor(views.len() - 2, &pos));
        accessors.push(format!(
            r#"{{"bufferView":{},"componentType":5121,"normalized":true,"count":{},"type":"VEC4"}}"#,
            views.len() - 1,
            points.len()
        ));
        meshes.push(format!(
            r#"{{"name":"points","primitives":[{{"attributes":{{"POSITION":{},"COLOR_0":{}}},"mode":0,"material":0}}]}}"#,
            accessors.len() - 2,
            accessors.len() - 1
        ));
        nodes.push(format!(
            r#"{{"name":"points","mesh":{}}}"#,
            meshes.len() - 1
        ));
        children.push(nodes.len());
    }
    if !lines.is_empty() {
        let off = bin.len();
        for p in &lines {
            for v in p {
                bin.extend(v.to_le_bytes());
            }
        }
        views.push((off, bin.len() - off));
        accessors.push(position_accessor(views.len() - 1, &lines));
        meshes.push(format!(
            r#"{{"name":"cameras","primitives":[{{"attributes":{{"POSITION":{}}},"mode":1,"material":1}}]}}"#,
            accessors.len() - 1
        ));
        nodes.push(format!(
            r#"{{"name":"cameras","mesh":{}}}"#,
            meshes.len() - 1
        ));
        children.push(nodes.len());
    }
    let lc = scene.line_color;
    let mut json = String::from(r#"{"asset":{"version":"2.0","generator":"parallax"},"#);
    json.push_str(r#""extensionsUsed":["KHR_materials_unlit"],"#);
    json.push_str(r#""scene":0,"scenes":[{"name":"parallax model","nodes":[0]}],"#);
    let child_list: Vec<String> = children.iter().map(|c| c.to_string()).collect();
    let root = if child_list.is_empty() {
        r#"{"name":"parallax model","rotation":[1.0,0.0,0.0,0.0]}"#.to_string()
    } else {
        format!(
            r#"{{"name":"parallax model","rotation":[1.0,0.0,0.0,0.0],"children":[{}]}}"#,
            child_list.join(",")
        )
    };
    let mut all_nodes = vec![root];
    all_nodes.extend(nodes);
    json.push_str(&format!(r#""nodes":[{}],"#, all_nodes.join(",")));
    if !meshes.is_empty() {
        json.push_str(&format!(r#""meshes":[{}],"#, meshes.join(",")));
        json.push_str(&format!(
            r#""materials":[{{"name":"points","pbrMetallicRoughness":{{"baseColorFactor":[1.0,1.0,1.0,1.0],"metallicFactor":0.0}},"extensions":{{"KHR_materials_unlit":{{}}}}}},{{"name":"cameras","pbrMetallicRoughness":{{"baseColorFactor":[{:?},{:?},{:?},1.0],"metallicFactor":0.0}},"extensions":{{"KHR_materials_unlit":{{}}}}}}],"#,
            lc[0], lc[1], lc[2]
        ));
        json.push_str(&format!(r#""accessors":[{}],"#, accessors.join(",")));
        let vs: Vec<String> = views
            .iter()
            .map(|(o, l)| format!(r#"{{"buffer":0,"byteOffset":{o},"byteLength":{l}}}"#))
            .collect();
        json.push_str(&format!(r#""bufferViews":[{}],"#, vs.join(",")));
        json.push_str(&format!(r#""buffers":[{{"byteLength":{}}}],"#, bin.len()));
    }
    json.pop(); // trailing comma
    json.push('}');
    let mut json = json.into_bytes();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&json);
    if !bin.is_empty() {
        out.extend((bin.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(&bin);
    }
    out
}

/// Writes the scene to `path` atomically.
pub fn write_glb(path: &Path, scene: &GltfScene) -> std::io::Result<()> {
    crate::write_atomic(path, &glb_bytes(scene))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunks(b: &[u8]) -> (String, usize) {
        assert_eq!(&b[0..4], b"glTF");
        assert_eq!(
            u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize,
            b.len()
        );
        let jl = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        assert_eq!(&b[16..20], b"JSON");
        let json = String::from_utf8(b[20..20 + jl].to_vec()).unwrap();
        let rest = b.len() - 20 - jl;
        (json, rest)
    }

    #[test]
    fn layout_is_aligned_and_json_parses() {
        let pts = [[0.0f32, 1.0, 2.0], [3.0, -4.0, 5.0], [f32::NAN, 0.0, 0.0]];
        let cols = [[255u8, 0, 0], [0, 255, 0], [0, 0, 255]];
        let lines = [[[0.0f32, 0.0, 0.0], [1.0, 1.0, 1.0]]];
        let b = glb_bytes(&GltfScene {
            points: &pts,
            colors: &cols,
            lines: &lines,
            line_color: [1.0, 0.0, 0.0],
        });
        assert_eq!(b.len() % 4, 0);
        let (json, rest) = chunks(&b);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        // Two finite points (12 + 4 bytes each) and one segment (24 bytes).
        assert_eq!(v["buffers"][0]["byteLength"], 2 * 16 + 24);
        assert_eq!(rest, 8 + 56);
        assert_eq!(v["accessors"][0]["count"], 2);
        assert_eq!(v["accessors"][0]["min"][1], -4.0);
        // Empty scene: still a valid file with just the root node.
        let b = glb_bytes(&GltfScene {
            points: &[],
            colors: &[],
            lines: &[],
            line_color: [1.0, 0.0, 0.0],
        });
        let (json, rest) = chunks(&b);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(rest, 0);
        assert!(v.get("buffers").is_none());
    }
}
