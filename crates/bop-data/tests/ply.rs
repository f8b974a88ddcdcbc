//! PLY meshes: both encodings, any property layout, and damaged files refused by name.

use std::path::Path;

use bop_data::{PlyMesh, parse_ply, read_ply};

use crate::common::{message_naming, write};

/// A binary little-endian PLY of the given header lines (after `format`) and body.
fn binary(header: &str, body: &[u8]) -> Vec<u8> {
    let mut bytes =
        format!("ply\nformat binary_little_endian 1.0\n{header}end_header\n").into_bytes();
    bytes.extend_from_slice(body);
    bytes
}

/// The mesh of a tetrahedron-like triangle pair, with `x y z` as `float`.
fn two_triangles_binary() -> Vec<u8> {
    let mut body = Vec::new();
    for (k, v) in [
        [0.1f32, 0.2, 0.3],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
    .iter()
    .enumerate()
    {
        // A leading uchar and a trailing double around x y z, skipped.
        body.push(k as u8);
        for c in v {
            body.extend_from_slice(&c.to_le_bytes());
        }
        body.extend_from_slice(&7.5f64.to_le_bytes());
    }
    for face in [[0i32, 1, 2], [0, 2, 3]] {
        body.push(3);
        for i in face {
            body.extend_from_slice(&i.to_le_bytes());
        }
        // A per-face list of two uchar texture ids, skipped.
        body.push(2);
        body.extend_from_slice(&[9, 9]);
    }
    binary(
        "element vertex 4\nproperty uchar flags\nproperty float x\nproperty float y\nproperty float z\nproperty double quality\n\
         element face 2\nproperty list uchar int vertex_indices\nproperty list uchar uchar texids\n",
        &body,
    )
}

fn error(bytes: &[u8]) -> String {
    let path = Path::new("obj_000001.ply");
    message_naming(parse_ply(bytes, path), path)
}

#[test]
fn binary_floats_are_widened_from_f32_and_other_properties_are_skipped() {
    let mesh = parse_ply(&two_triangles_binary(), Path::new("m.ply")).unwrap();
    assert_eq!(mesh.vertices_mm.len(), 4);
    // 0.1f32 widened, as struct.unpack("<f") gives it: 0.10000000149011612.
    assert_eq!(
        mesh.vertices_mm[0],
        [f64::from(0.1f32), f64::from(0.2f32), f64::from(0.3f32)]
    );
    assert_eq!(mesh.vertices_mm[0][0], 0.10000000149011612);
    assert_eq!(mesh.faces, [[0, 1, 2], [0, 2, 3]]);
}

#[test]
fn binary_doubles_and_other_element_orders_read() {
    let mut body = Vec::new();
    // An `edge` element first (skipped by its fixed size), then double z y x.
    body.extend_from_slice(&[1, 0, 0, 0, 2, 0, 0, 0]);
    for v in [[0.1f64, 0.2, 0.3], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]] {
        for c in v {
            body.extend_from_slice(&c.to_le_bytes());
        }
    }
    body.push(3);
    for i in [2u32, 1, 0] {
        body.extend_from_slice(&i.to_le_bytes());
    }
    let bytes = binary(
        "element edge 1\nproperty int vertex1\nproperty int vertex2\n\
         element vertex 3\nproperty double z\nproperty double y\nproperty double x\n\
         element face 1\nproperty list uchar uint vertex_index\n",
        &body,
    );
    let mesh = parse_ply(&bytes, Path::new("m.ply")).unwrap();
    assert_eq!(
        mesh.vertices_mm,
        [[0.3, 0.2, 0.1], [6.0, 5.0, 4.0], [9.0, 8.0, 7.0]]
    );
    assert_eq!(mesh.faces, [[2, 1, 0]]);
}

#[test]
fn ascii_coordinates_are_the_text_parsed_to_f64_whatever_the_declared_type() {
    let text = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nelement vertex 3\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                property list uchar float uv\r\nproperty uchar red\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
                0.1 -23.0565 1e2 2 0.5 0.5 255 \r\n1 2 3 0 7\r\n4 5 6 1 0.25 8\r\n3 0 1 2\r\n";
    let mesh = parse_ply(text.as_bytes(), Path::new("m.ply")).unwrap();
    // 0.1 stays the f64 0.1 although the header says float: bop_toolkit's float(text).
    assert_eq!(
        mesh.vertices_mm,
        [[0.1, -23.0565, 100.0], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    );
    assert_eq!(mesh.faces, [[0, 1, 2]]);
    // A point cloud without faces is a mesh without faces.
    let cloud = "ply\nformat ascii 1.0\nelement vertex 1\nproperty double x\nproperty double y\nproperty double z\nend_header\n1 2 3\n";
    assert_eq!(
        parse_ply(cloud.as_bytes(), Path::new("c.ply")).unwrap(),
        PlyMesh {
            vertices_mm: vec![[1.0, 2.0, 3.0]],
            faces: vec![],
            colors: Vec::new(),
        }
    );
}

#[test]
fn a_ply_with_no_vertices_is_refused() {
    let expected =
        "obj_000001.ply: PLY holds no vertices; a mesh needs `element vertex N` with N > 0";
    assert_eq!(
        error(&binary(
            "element vertex 0\nproperty float x\nproperty float y\nproperty float z\n",
            &[]
        )),
        expected
    );
    assert_eq!(
        error(&binary(
            "element face 0\nproperty list uchar int vertex_indices\n",
            &[]
        )),
        expected
    );
}

#[test]
fn unsupported_encodings_and_headers_are_refused_naming_the_line() {
    let big =
        b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n";
    assert_eq!(
        error(big),
        "obj_000001.ply:2: PLY header: binary_big_endian is not supported; convert the mesh to binary_little_endian or ascii"
    );
    let cases: [(&[u8], &str); 7] = [
        (b"PLY\n", "obj_000001.ply:1: PLY header: the file does not start with the line `ply`"),
        (b"ply\nformat ascii 2.0\n", "obj_000001.ply:2: PLY header: format version `2.0` is not 1.0"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\n", "obj_000001.ply:4: PLY header: unknown property type `half`"),
        (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nend_header\n", "obj_000001.ply:3: PLY header: element `vertex` has no property `z`"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "obj_000001.ply:5: PLY header: the file ends before `end_header`"),
        (b"ply\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n", "obj_000001.ply:6: PLY header: no `format` line before `end_header`"),
        (b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar float vertex_indices\nend_header\n", "obj_000001.ply:3: PLY header: face indices of a floating-point type"),
    ];
    for (bytes, expected) in cases {
        assert_eq!(error(bytes), expected);
    }
}

#[test]
fn a_truncated_binary_ply_is_refused_before_allocating_for_its_counts() {
    let full = two_triangles_binary();
    // Cut inside the last face's second list.
    let message = error(&full[..full.len() - 1]);
    assert!(
        message.ends_with(": the file ends inside face 1"),
        "{message}"
    );
    // Cut inside the vertices: their count no longer fits what follows, refused unread.
    let message = error(&full[..full.len() - 40]);
    assert!(
        message
            .contains("element `vertex` claims 4 items of at least 21 bytes, but 76 bytes follow"),
        "{message}"
    );
    // A face cut after its first index: three indices are needed, so it is refused unread.
    let mut body = Vec::new();
    for c in [0f32, 0.0, 0.0] {
        body.extend_from_slice(&c.to_le_bytes());
    }
    body.push(3);
    body.extend_from_slice(&0i32.to_le_bytes());
    let bytes = binary(
        "element vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n",
        &body,
    );
    let message = error(&bytes);
    assert!(
        message.ends_with("element `face` claims 1 items of at least 13 bytes, but 5 bytes follow"),
        "{message}"
    );
    // A header claiming 2^60 vertices over 12 bytes.
    let huge = binary(
        "element vertex 1152921504606846976\nproperty float x\nproperty float y\nproperty float z\n",
        &[0; 12],
    );
    assert_eq!(
        error(&huge),
        "obj_000001.ply: PLY byte 133: element `vertex` claims 1152921504606846976 items of at least 12 bytes, but 12 bytes follow"
    );
}

#[test]
fn non_triangles_bad_indices_and_bad_values_are_refused_naming_the_item() {
    let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
    let cases = [
        (
            "4 0 1 2 2\n",
            "obj_000001.ply: PLY line 13, face 0: a face of 4 vertices; only triangles are read (as bop_toolkit's load_ply)",
        ),
        (
            "3 0 1 3\n",
            "obj_000001.ply: PLY face 0: indices [0, 1, 3] reach outside the 3 vertices",
        ),
        (
            "3 0 1 -1\n",
            "obj_000001.ply: PLY line 13, face 0: vertex index -1 is not 0..=4294967295",
        ),
        (
            "3 0 1    \n",
            "obj_000001.ply: PLY line 13, face 0: the line ends before the third vertex index",
        ),
        (
            "3 0 1 2 5\n",
            "obj_000001.ply: PLY line 13, face 0: more values than the 1 properties of `face`",
        ),
        (
            "",
            "obj_000001.ply: PLY line 13: element `face` claims 1 items of at least 8 bytes, but 0 bytes follow",
        ),
        (
            "        \n",
            "obj_000001.ply: PLY line 13, face 0: the line ends before the count of `vertex_indices`",
        ),
    ];
    for (face, expected) in cases {
        assert_eq!(
            error(format!("{head}{face}").as_bytes()),
            expected,
            "{face:?}"
        );
    }
    let nan = head.replace("1 0 0\n", "1 nan 0\n");
    assert_eq!(
        error(format!("{nan}3 0 1 2\n").as_bytes()),
        "obj_000001.ply: PLY line 11, vertex 1: position [1.0, NaN, 0.0] is not finite"
    );
    let word = head.replace("1 0 0\n", "1 x 0\n");
    assert_eq!(
        error(format!("{word}3 0 1 2\n").as_bytes()),
        "obj_000001.ply: PLY line 11, vertex 1: `y` value `x` is not a number"
    );
}

#[test]
fn a_file_on_disk_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "obj_000002.ply",
        b"ply\nformat binary_big_endian 1.0\n",
    );
    message_naming(read_ply(&path), &path);
}

#[test]
fn vertex_colours_are_read_in_both_encodings_and_only_when_all_three_are_declared() {
    let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n\
element face 0\nproperty list uchar int vertex_indices\nend_header\n\
1 2 3 148 57 57 255\n4 5 6 0 255 300 255\n";
    // 300 is out of a uchar's range: clamped, as any colour integer.
    let mesh = parse_ply(ascii, Path::new("m.ply")).unwrap();
    assert_eq!(mesh.colors, vec![[148, 57, 57], [0, 255, 255]]);
    assert_eq!(mesh.vertices_mm[1], [4.0, 5.0, 6.0]);

    let mut body = Vec::new();
    for (xyz, rgb) in [
        ([0f32, 0.0, 0.0], [0f32, 0.5, 1.0]),
        ([1.0, 0.0, 0.0], [2.0, -1.0, 0.25]),
    ] {
        for c in xyz.iter().chain(&rgb) {
            body.extend_from_slice(&c.to_le_bytes());
        }
    }
    let bytes = binary(
        "element vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
         property float red\nproperty float green\nproperty float blue\n",
        &body,
    );
    let mesh = parse_ply(&bytes, Path::new("m.ply")).unwrap();
    // Float colours are 0..=1, clamped.
    assert_eq!(mesh.colors, vec![[0, 128, 255], [255, 0, 64]]);

    let no_blue = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nend_header\n1 2 3 4 5\n";
    let mesh = parse_ply(no_blue, Path::new("m.ply")).unwrap();
    assert!(mesh.colors.is_empty());
}

#[test]
fn lm_o_models_carry_one_colour_per_vertex() {
    let Some(dir) = crate::common::sample_dir("lm_o_models_carry_one_colour_per_vertex") else {
        return;
    };
    let mesh = read_ply(&dir.join("models/obj_000001.ply")).unwrap();
    assert_eq!(mesh.colors.len(), mesh.vertices_mm.len());
    // The ape is brown-red: its mean colour has more red than green or blue.
    let mean = |k: usize| {
        mesh.colors.iter().map(|c| f64::from(c[k])).sum::<f64>() / mesh.colors.len() as f64
    };
    assert!(
        mean(0) > mean(1) + 20.0 && mean(0) > mean(2) + 20.0,
        "{} {} {}",
        mean(0),
        mean(1),
        mean(2)
    );
}
