//! glTF 2.0 binary (`.glb`) export of a sparse model: coloured points, camera
//! frusta as line segments and textured meshes (a planar model's planes, their
//! JPEG textures embedded), unlit (`KHR_materials_unlit`), so that any glTF viewer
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
    /// Textured triangle meshes, each with its own texture.
    pub textured: &'a [TexturedMesh<'a>],
    /// Segments of the model itself (3D lines), apart from the cameras', in their
    /// own colour.
    pub edges: &'a [[[f32; 3]; 2]],
    pub edge_color: [f32; 3],
}

/// A triangle mesh with one JPEG texture. Texture coordinates in glTF's
/// convention: `(0, 0)` at the texture's top-left corner.
pub struct TexturedMesh<'a> {
    pub name: &'a str,
    pub positions: &'a [[f32; 3]],
    pub texcoords: &'a [[f32; 2]],
    pub triangles: &'a [[u32; 3]],
    /// The texture, JPEG-encoded.
    pub jpeg: &'a [u8],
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

/// A JSON string literal.
fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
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
    let mut materials = vec![
        r#"{"name":"points","pbrMetallicRoughness":{"baseColorFactor":[1.0,1.0,1.0,1.0],"metallicFactor":0.0},"extensions":{"KHR_materials_unlit":{}}}"#.to_string(),
        format!(
            r#"{{"name":"cameras","pbrMetallicRoughness":{{"baseColorFactor":[{:?},{:?},{:?},1.0],"metallicFactor":0.0}},"extensions":{{"KHR_materials_unlit":{{}}}}}}"#,
            scene.line_color[0], scene.line_color[1], scene.line_color[2]
        ),
    ];
    let mut images = Vec::new();
    let mut textures = Vec::new();
    for m in scene.textured {
        let n = m.positions.len();
        let ok = n >= 3
            && m.texcoords.len() == n
            && !m.triangles.is_empty()
            && m.triangles.iter().flatten().all(|&i| (i as usize) < n)
            && m.positions.iter().all(|p| p.iter().all(|v| v.is_finite()))
            && m.texcoords.iter().all(|t| t.iter().all(|v| v.is_finite()))
            && !m.jpeg.is_empty();
        if !ok {
            continue;
        }
        let mut push_view = |bytes: &mut dyn Iterator<Item = u8>, bin: &mut Vec<u8>| {
            while !bin.len().is_multiple_of(4) {
                bin.push(0);
            }
            let off = bin.len();
            bin.extend(bytes);
            views.push((off, bin.len() - off));
            views.len() - 1
        };
        let pos = push_view(
            &mut m.positions.iter().flatten().flat_map(|v| v.to_le_bytes()),
            &mut bin,
        );
        let tex = push_view(
            &mut m.texcoords.iter().flatten().flat_map(|v| v.to_le_bytes()),
            &mut bin,
        );
        let idx = push_view(
            &mut m.triangles.iter().flatten().flat_map(|v| v.to_le_bytes()),
            &mut bin,
        );
        let img = push_view(&mut m.jpeg.iter().copied(), &mut bin);
        accessors.push(position_accessor(pos, m.positions));
        accessors.push(format!(
            r#"{{"bufferView":{tex},"componentType":5126,"count":{n},"type":"VEC2"}}"#
        ));
        accessors.push(format!(
            r#"{{"bufferView":{idx},"componentType":5125,"count":{},"type":"SCALAR"}}"#,
            3 * m.triangles.len()
        ));
        images.push(format!(r#"{{"bufferView":{img},"mimeType":"image/jpeg"}}"#));
        textures.push(format!(r#"{{"sampler":0,"source":{}}}"#, images.len() - 1));
        let name = json_string(m.name);
        materials.push(format!(
            r#"{{"name":{name},"pbrMetallicRoughness":{{"baseColorTexture":{{"index":{}}},"metallicFactor":0.0}},"doubleSided":true,"extensions":{{"KHR_materials_unlit":{{}}}}}}"#,
            textures.len() - 1
        ));
        let a = accessors.len();
        meshes.push(format!(
            r#"{{"name":{name},"primitives":[{{"attributes":{{"POSITION":{},"TEXCOORD_0":{}}},"indices":{},"mode":4,"material":{}}}]}}"#,
            a - 3,
            a - 2,
            a - 1,
            materials.len() - 1
        ));
        nodes.push(format!(r#"{{"name":{name},"mesh":{}}}"#, meshes.len() - 1));
        children.push(nodes.len());
    }
    let edges: Vec<[f32; 3]> = scene
        .edges
        .iter()
        .filter(|s| finite(&s[0]) && finite(&s[1]))
        .flat_map(|s| [s[0], s[1]])
        .collect();
    if !edges.is_empty() {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let off = bin.len();
        for p in &edges {
            for v in p {
                bin.extend(v.to_le_bytes());
            }
        }
        views.push((off, bin.len() - off));
        accessors.push(position_accessor(views.len() - 1, &edges));
        let c = scene.edge_color;
        materials.push(format!(
            r#"{{"name":"lines","pbrMetallicRoughness":{{"baseColorFactor":[{:?},{:?},{:?},1.0],"metallicFactor":0.0}},"extensions":{{"KHR_materials_unlit":{{}}}}}}"#,
            c[0], c[1], c[2]
        ));
        meshes.push(format!(
            r#"{{"name":"lines","primitives":[{{"attributes":{{"POSITION":{}}},"mode":1,"material":{}}}]}}"#,
            accessors.len() - 1,
            materials.len() - 1
        ));
        nodes.push(format!(r#"{{"name":"lines","mesh":{}}}"#, meshes.len() - 1));
        children.push(nodes.len());
    }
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
        json.push_str(&format!(r#""materials":[{}],"#, materials.join(",")));
        if !textures.is_empty() {
            json.push_str(
                r#""samplers":[{"magFilter":9729,"minFilter":9729,"wrapS":33071,"wrapT":33071}],"#,
            );
            json.push_str(&format!(r#""images":[{}],"#, images.join(",")));
            json.push_str(&format!(r#""textures":[{}],"#, textures.join(",")));
        }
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
            textured: &[],
            edges: &[],
            edge_color: [0.0, 0.0, 0.0],
        });
        assert_eq!(b.len() % 4, 0);
        let (json, rest) = chunks(&b);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        // Two finite points (12 + 4 bytes each) and one segment (24 bytes).
        assert_eq!(v["buffers"][0]["byteLength"], 2 * 16 + 24);
        assert_eq!(rest, 8 + 56);
        assert_eq!(v["accessors"][0]["count"], 2);
        assert_eq!(v["accessors"][0]["min"][1], -4.0);
        // A textured triangle (a JPEG of 2 x 2 pixels) after the points, and one
        // with an index out of range, which is left out.
        let jpeg = crate::RgbImage {
            width: 2,
            height: 2,
            data: vec![[200, 10, 10]; 4],
        }
        .to_jpeg(90);
        let pos = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let uv = [[0.0f32, 1.0], [1.0, 1.0], [0.0, 0.0]];
        let meshes = [
            TexturedMesh {
                name: "plane \"0\"",
                positions: &pos,
                texcoords: &uv,
                triangles: &[[0, 1, 2]],
                jpeg: &jpeg,
            },
            TexturedMesh {
                name: "broken",
                positions: &pos,
                texcoords: &uv,
                triangles: &[[0, 1, 3]],
                jpeg: &jpeg,
            },
        ];
        let b = glb_bytes(&GltfScene {
            points: &pts,
            colors: &cols,
            lines: &[],
            line_color: [1.0, 0.0, 0.0],
            textured: &meshes,
            edges: &[[[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]],
            edge_color: [0.0, 0.0, 1.0],
        });
        let (json, _) = chunks(&b);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["images"].as_array().unwrap().len(), 1);
        assert_eq!(v["textures"][0]["source"], 0);
        assert_eq!(v["materials"].as_array().unwrap().len(), 4);
        assert_eq!(v["materials"][2]["name"], "plane \"0\"");
        let prim = &v["meshes"][1]["primitives"][0];
        assert_eq!(prim["mode"], 4);
        assert_eq!(prim["material"], 2);
        assert_eq!(
            v["accessors"][prim["indices"].as_u64().unwrap() as usize]["count"],
            3
        );
        // Points, the textured plane and the edges.
        assert_eq!(v["meshes"].as_array().unwrap().len(), 3);
        assert_eq!(v["meshes"][2]["primitives"][0]["mode"], 1);
        assert_eq!(v["materials"][3]["name"], "lines");
        for view in v["bufferViews"].as_array().unwrap() {
            assert_eq!(view["byteOffset"].as_u64().unwrap() % 4, 0);
        }
        // The embedded image is the JPEG, byte for byte.
        let iv = &v["bufferViews"][v["images"][0]["bufferView"].as_u64().unwrap() as usize];
        let start = 20 + json.len() + 8 + iv["byteOffset"].as_u64().unwrap() as usize;
        let len = iv["byteLength"].as_u64().unwrap() as usize;
        let json_padded = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        assert_eq!(json_padded, json.len());
        assert_eq!(&b[start..start + len], &jpeg[..]);
        // Empty scene: still a valid file with just the root node.
        let b = glb_bytes(&GltfScene {
            points: &[],
            colors: &[],
            lines: &[],
            line_color: [1.0, 0.0, 0.0],
            textured: &[],
            edges: &[],
            edge_color: [0.0, 0.0, 0.0],
        });
        let (json, rest) = chunks(&b);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(rest, 0);
        assert!(v.get("buffers").is_none());
    }
}
