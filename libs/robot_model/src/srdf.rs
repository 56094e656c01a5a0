//! The part of an SRDF (MoveIt's Semantic Robot Description Format) this crate uses: the
//! `<disable_collisions link1=".." link2=".." reason=".."/>` list.

use quick_xml::events::Event;

use crate::error::CollisionError;

/// One `<disable_collisions>` entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DisabledPair {
    /// First link name.
    pub link1: String,
    /// Second link name.
    pub link2: String,
    /// The `reason` attribute (`Adjacent`, `Never`, `Default`, ...), empty when absent.
    pub reason: String,
}

/// Parses the `<disable_collisions>` elements of an SRDF document; `source_name` (the file
/// path) is used in error messages.
pub fn parse_disabled_pairs(
    xml: &str,
    source_name: &str,
) -> Result<Vec<DisabledPair>, CollisionError> {
    let err = |message: String| CollisionError::SrdfParse {
        source_name: source_name.to_string(),
        message,
    };
    let mut reader = quick_xml::Reader::from_str(xml);
    let mut out = Vec::new();
    let mut saw_robot = false;
    loop {
        let pos = reader.buffer_position();
        match reader.read_event() {
            Err(e) => return Err(err(format!("XML error at byte {pos}: {e}"))),
            Ok(Event::Eof) => break,
            Ok(Event::Start(e)) | Ok(Event::Empty(e)) => {
                let name = e.name();
                if name.as_ref() == b"robot" {
                    saw_robot = true;
                }
                if name.as_ref() != b"disable_collisions" {
                    continue;
                }
                let (mut link1, mut link2, mut reason) = (None, None, String::new());
                for attr in e.attributes() {
                    let attr =
                        attr.map_err(|e| err(format!("bad attribute at byte {pos}: {e}")))?;
                    let value = attr
                        .unescape_value()
                        .map_err(|e| err(format!("bad attribute value at byte {pos}: {e}")))?
                        .into_owned();
                    match attr.key.as_ref() {
                        b"link1" => link1 = Some(value),
                        b"link2" => link2 = Some(value),
                        b"reason" => reason = value,
                        _ => {}
                    }
                }
                match (link1, link2) {
                    (Some(link1), Some(link2)) => out.push(DisabledPair {
                        link1,
                        link2,
                        reason,
                    }),
                    _ => {
                        return Err(err(format!(
                            "<disable_collisions> at byte {pos} lacks link1 or link2"
                        )));
                    }
                }
            }
            Ok(_) => {}
        }
    }
    if !saw_robot {
        return Err(err("no <robot> element".into()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_pairs_and_reasons() {
        let xml = r#"<?xml version="1.0"?><robot name="r">
            <group name="arm"><joint name="j1"/></group>
            <disable_collisions link1="a" link2="b" reason="Adjacent"/>
            <disable_collisions link2="d" link1="c"></disable_collisions>
        </robot>"#;
        let pairs = parse_disabled_pairs(xml, "t.srdf").unwrap();
        assert_eq!(pairs.len(), 2);
        assert_eq!(
            (
                pairs[0].link1.as_str(),
                pairs[0].link2.as_str(),
                pairs[0].reason.as_str()
            ),
            ("a", "b", "Adjacent")
        );
        assert_eq!(
            (pairs[1].link1.as_str(), pairs[1].link2.as_str()),
            ("c", "d")
        );
    }

    #[test]
    fn missing_link_attribute_is_an_error_naming_the_file() {
        let err = parse_disabled_pairs(
            r#"<robot><disable_collisions link1="a"/></robot>"#,
            "x.srdf",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("x.srdf") && err.contains("link2"), "{err}");
    }

    #[test]
    fn malformed_xml_is_an_error() {
        assert!(
            parse_disabled_pairs(
                "<robot><disable_collisions link1='a' link2='b'></robot>",
                "y"
            )
            .is_err()
        );
    }
}
