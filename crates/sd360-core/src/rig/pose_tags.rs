//! The levelling tags consumer 360° cameras write into XMP (Google's Photo Sphere namespace,
//! `GPano:PosePitchDegrees`, `GPano:PoseRollDegrees`, `GPano:PoseHeadingDegrees`; Ricoh Theta and
//! others), as attributes or as elements.
//!
//! Google's definitions: pitch is the elevation of the image centre above the horizon; roll turns
//! the horizon counter-clockwise in the image as it grows (the camera turned clockwise about its
//! forward axis, seen from behind). So the camera frame in a level frame is `Ry(−pitch)·Rx(roll)`
//! (sd360 frames: x forward, y left, z up).

use crate::error::{Error, Result};
use glam::DMat3;
use std::path::Path;

const GPANO: &str = "http://ns.google.com/photos/1.0/panorama/";

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseTags {
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub heading_deg: Option<f64>,
}

impl PoseTags {
    /// Camera-frame rays into a level frame (z up along gravity), heading left out.
    pub fn camera_to_level(&self) -> DMat3 {
        DMat3::from_rotation_y(-self.pitch_deg.to_radians()) * DMat3::from_rotation_x(self.roll_deg.to_radians())
    }
}

/// The pose tags of an XMP packet; `Ok(None)` when it has no pitch and roll, an error message when
/// it has them but they are not numbers in range.
pub fn parse_xmp(xmp: &str) -> Result<Option<PoseTags>, String> {
    let doc = roxmltree::Document::parse(xmp).map_err(|e| format!("unreadable XMP: {e}"))?;
    let find = |name: &str| -> Option<String> {
        doc.descendants().find_map(|n| {
            if !n.is_element() {
                return None;
            }
            if let Some(a) = n.attributes().find(|a| a.namespace() == Some(GPANO) && a.name() == name) {
                return Some(a.value().to_string());
            }
            let tag = n.tag_name();
            (tag.namespace() == Some(GPANO) && tag.name() == name).then(|| n.text().unwrap_or("").trim().to_string())
        })
    };
    let value = |name: &str, limit: f64| -> Result<Option<f64>, String> {
        match find(name) {
            None => Ok(None),
            Some(text) => match text.parse::<f64>() {
                Ok(v) if v.is_finite() && v.abs() <= limit => Ok(Some(v)),
                _ => Err(format!("GPano:{name} is {text:?}, not a number of degrees within ±{limit}")),
            },
        }
    };
    let pitch = value("PosePitchDegrees", 90.0)?;
    let roll = value("PoseRollDegrees", 180.0)?;
    let heading = value("PoseHeadingDegrees", 360.0)?;
    Ok(match (pitch, roll) {
        (None, None) => None,
        (p, r) => Some(PoseTags { pitch_deg: p.unwrap_or(0.0), roll_deg: r.unwrap_or(0.0), heading_deg: heading }),
    })
}

/// The pose tags of an image file (JPEG or PNG), `None` when it has none.
pub fn read(path: &Path) -> Result<Option<PoseTags>> {
    let bytes = crate::io::input::read(path, crate::io::input::InputKind::Image)?;
    from_image_bytes(path, bytes)
}

/// The pose tags of an image file's bytes; `path` names them in errors.
pub fn from_image_bytes(path: &Path, bytes: Vec<u8>) -> Result<Option<PoseTags>> {
    use image::ImageDecoder;
    let decode_error = |e: image::ImageError| Error::Decode { path: path.to_owned(), message: e.to_string() };
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().map_err(|e| Error::io(path, e))?;
    let mut decoder = reader.into_decoder().map_err(decode_error)?;
    let Some(xmp) = decoder.xmp_metadata().map_err(decode_error)? else {
        return Ok(None);
    };
    let text = String::from_utf8_lossy(&xmp);
    parse_xmp(&text).map_err(|m| Error::data(path, m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn packet(body: &str) -> String {
        format!(
            r#"<?xpacket begin="" id="W5M0MpCehiHzreSzNTczkc9d"?><x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">{body}</rdf:RDF></x:xmpmeta><?xpacket end="w"?>"#
        )
    }

    #[test]
    fn attributes_and_elements_are_read() {
        let a = packet(&format!(
            r#"<rdf:Description rdf:about="" xmlns:GPano="{GPANO}" GPano:ProjectionType="equirectangular" GPano:PosePitchDegrees="1.5" GPano:PoseRollDegrees="-0.7"/>"#
        ));
        assert_eq!(parse_xmp(&a).unwrap(), Some(PoseTags { pitch_deg: 1.5, roll_deg: -0.7, heading_deg: None }));
        let e = packet(&format!(
            r#"<rdf:Description rdf:about="" xmlns:GPano="{GPANO}"><GPano:PosePitchDegrees> 2 </GPano:PosePitchDegrees><GPano:PoseHeadingDegrees>90</GPano:PoseHeadingDegrees></rdf:Description>"#
        ));
        assert_eq!(parse_xmp(&e).unwrap(), Some(PoseTags { pitch_deg: 2.0, roll_deg: 0.0, heading_deg: Some(90.0) }));
        assert_eq!(parse_xmp(&packet("")).unwrap(), None);
        let bad = packet(&format!(r#"<rdf:Description xmlns:GPano="{GPANO}" GPano:PoseRollDegrees="abc"/>"#));
        assert!(parse_xmp(&bad).unwrap_err().contains("PoseRollDegrees"));
    }

    #[test]
    fn levelling_follows_googles_definitions() {
        // Pitched up: the image centre ray points above the horizon.
        let up = PoseTags { pitch_deg: 10.0, roll_deg: 0.0, heading_deg: None }.camera_to_level() * DVec3::X;
        assert!((up.z - 10f64.to_radians().sin()).abs() < 1e-12);
        // Rolled clockwise seen from behind: the camera's left side rises.
        let left = PoseTags { pitch_deg: 0.0, roll_deg: 5.0, heading_deg: None }.camera_to_level() * DVec3::Y;
        assert!(left.z > 0.08);
    }

    #[test]
    fn tags_are_read_from_a_jpeg_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("theta.jpg");
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
            .encode(&[128u8; 8 * 4 * 3], 8, 4, image::ExtendedColorType::Rgb8)
            .unwrap();
        let xmp = packet(&format!(r#"<rdf:Description xmlns:GPano="{GPANO}" GPano:PosePitchDegrees="0.4" GPano:PoseRollDegrees="-1.25"/>"#));
        let mut segment = b"http://ns.adobe.com/xap/1.0/\0".to_vec();
        segment.extend(xmp.as_bytes());
        let len = (segment.len() + 2) as u16;
        let mut file = jpeg[..2].to_vec();
        file.extend([0xFF, 0xE1]);
        file.extend(len.to_be_bytes());
        file.extend(segment);
        file.extend(&jpeg[2..]);
        std::fs::write(&path, file).unwrap();
        assert_eq!(read(&path).unwrap(), Some(PoseTags { pitch_deg: 0.4, roll_deg: -1.25, heading_deg: None }));
        std::fs::write(&path, &jpeg).unwrap();
        assert_eq!(read(&path).unwrap(), None);
    }
}
