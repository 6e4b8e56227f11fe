//! PLY point clouds: `float x y z` + `uchar red green blue`, binary little-endian by default
//! (compact, read by MeshLab, CloudCompare, Open3D and plyfile) or ASCII on request.

use super::write_atomic;
use crate::error::Result;
use crate::pointcloud::PointCloud;
use std::io::Write;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyFormat {
    #[default]
    BinaryLittleEndian,
    Ascii,
}

/// The frame of a cloud made from the top camera's depth map as it came.
pub const TOP_FRAME: &str = "top camera frame";
/// The frame of a cloud made in a rig's aligned view (`sd360 infer --rig --frame rig`).
pub const RIG_FRAME: &str = "rig frame (z along the baseline)";

/// Writes a cloud whose points are in `frame` (recorded in the header, e.g. [`TOP_FRAME`]).
pub fn write_ply(path: &Path, cloud: &PointCloud, format: PlyFormat, frame: &str) -> Result<()> {
    write_atomic(path, |w| encode(w, cloud, format, frame))
}

fn encode(w: &mut dyn Write, cloud: &PointCloud, format: PlyFormat, frame: &str) -> std::io::Result<()> {
    let format_name = match format {
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::Ascii => "ascii",
    };
    write!(
        w,
        "ply\nformat {format_name} 1.0\ncomment sd360 point cloud, {frame}, metres, z up\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        cloud.len()
    )?;
    for (p, c) in cloud.points.iter().zip(&cloud.colors) {
        match format {
            PlyFormat::BinaryLittleEndian => {
                for v in p {
                    w.write_all(&v.to_le_bytes())?;
                }
                w.write_all(c)?;
            }
            PlyFormat::Ascii => writeln!(w, "{} {} {} {} {} {}", p[0], p[1], p[2], c[0], c[1], c[2])?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> PointCloud {
        PointCloud {
            points: vec![[1.0, -2.5, 0.125], [0.0, 0.0, 3.0]],
            colors: vec![[255, 0, 7], [1, 2, 3]],
        }
    }

    #[test]
    fn binary_layout_is_15_bytes_per_vertex() {
        let mut buf = Vec::new();
        encode(&mut buf, &cloud(), PlyFormat::BinaryLittleEndian, TOP_FRAME).unwrap();
        let header_end = buf.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let body = &buf[header_end..];
        assert_eq!(body.len(), 2 * 15);
        assert_eq!(f32::from_le_bytes(body[4..8].try_into().unwrap()), -2.5);
        assert_eq!(&body[12..15], &[255, 0, 7]);
        assert!(std::str::from_utf8(&buf[..header_end]).unwrap().contains("element vertex 2"));
    }

    #[test]
    fn ascii_lists_one_vertex_per_line() {
        let mut buf = Vec::new();
        encode(&mut buf, &cloud(), PlyFormat::Ascii, TOP_FRAME).unwrap();
        let text = String::from_utf8(buf).unwrap();
        assert!(text.ends_with("end_header\n1 -2.5 0.125 255 0 7\n0 0 3 1 2 3\n"), "{text}");
    }
}
