//! TOML input with errors that name the key and the line.
//!
//! The same message style as the pipeline config (`transport::config`): `key `objects[3].size_m`:
//! invalid length 2, expected 3 (line 17)`. Semantic checks done after deserialisation find
//! the line of the key they complain about with [`line_of`].

use serde::de::DeserializeOwned;

/// A TOML document that did not fit the expected structure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct TomlIssue {
    /// Dotted key path, e.g. `objects[3].size_m`; empty for the whole document.
    pub key: String,
    /// What was wrong, with ` (line N)` when the position is known.
    pub message: String,
}

/// Deserialises `text` into `T`, tracking the key path of the first error.
pub(crate) fn parse<T: DeserializeOwned>(text: &str) -> Result<T, TomlIssue> {
    let de = toml::Deserializer::parse(text).map_err(|e| TomlIssue {
        key: String::new(),
        message: with_line(text, e.span(), e.message()),
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        TomlIssue {
            key: if key == "." { String::new() } else { key },
            message: with_line(text, inner.span(), inner.message()),
        }
    })
}

fn with_line(text: &str, span: Option<std::ops::Range<usize>>, message: &str) -> String {
    match span.and_then(|s| line_at(text, s.start)) {
        Some(line) => format!("{message} (line {line})"),
        None => message.to_string(),
    }
}

fn line_at(text: &str, offset: usize) -> Option<usize> {
    (offset <= text.len()).then(|| text[..offset].matches('\n').count() + 1)
}

/// `message` with ` (line N)` appended, N being the line of `key` in `text` (or of its
/// deepest existing parent).
pub(crate) fn at_key(text: &str, key: &str, message: impl Into<String>) -> TomlIssue {
    let message = message.into();
    let message = match line_of(text, key) {
        Some(line) => format!("{message} (line {line})"),
        None => message,
    };
    TomlIssue {
        key: key.to_string(),
        message,
    }
}

/// The 1-based line where `key` (a path such as `objects[3].size_m`) is written in `text`;
/// when the last part of the path is absent, the line of the deepest part that exists.
pub(crate) fn line_of(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut best: Option<usize> = None;
    let mut table: Option<&DeTable<'_>> = Some(doc.get_ref());
    let mut value: Option<&toml::Spanned<DeValue<'_>>> = None;
    for segment in segments(key) {
        match segment {
            Segment::Key(k) => {
                let t = match (table, value) {
                    (Some(t), None) => t,
                    (_, Some(v)) => match v.get_ref().as_table() {
                        Some(t) => t,
                        None => break,
                    },
                    (None, None) => break,
                };
                match t.get(k) {
                    Some(v) => {
                        // The key's own position reads better than the value's for tables.
                        let pos = t
                            .keys()
                            .find(|name| name.get_ref().as_ref() == k)
                            .map(|name| name.span().start)
                            .unwrap_or(v.span().start);
                        best = line_at(text, pos).or(best);
                        value = Some(v);
                        table = None;
                    }
                    None => break,
                }
            }
            Segment::Index(i) => {
                let Some(array) = value.and_then(|v| v.get_ref().as_array()) else {
                    break;
                };
                match array.get(i) {
                    Some(v) => {
                        best = line_at(text, v.span().start).or(best);
                        value = Some(v);
                    }
                    None => break,
                }
            }
        }
    }
    best
}

enum Segment<'a> {
    Key(&'a str),
    Index(usize),
}

fn segments(key: &str) -> Vec<Segment<'_>> {
    let mut out = Vec::new();
    for part in key.split('.').filter(|p| !p.is_empty()) {
        let (name, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if !name.is_empty() {
            out.push(Segment::Key(name));
        }
        while let Some(stripped) = rest.strip_prefix('[') {
            let Some(end) = stripped.find(']') else { break };
            if let Ok(i) = stripped[..end].parse() {
                out.push(Segment::Index(i));
            }
            rest = &stripped[end + 1..];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = "a = 1\n[b]\nc = 2\n\n[[objects]]\nname = \"x\"\n\n[[objects]]\nname = \"y\"\nsize_m = [1, 2]\n";

    #[test]
    fn finds_lines_of_nested_keys() {
        assert_eq!(line_of(DOC, "a"), Some(1));
        assert_eq!(line_of(DOC, "b.c"), Some(3));
        assert_eq!(line_of(DOC, "objects[1].size_m"), Some(10));
        assert_eq!(line_of(DOC, "objects[1].name"), Some(9));
        // Missing last part: the deepest existing parent.
        let parent = line_of(DOC, "objects[0].size_m").unwrap();
        assert!((5..=6).contains(&parent), "{parent}");
        assert_eq!(line_of(DOC, "zz"), None);
    }

    #[test]
    fn serde_errors_carry_key_and_line() {
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct O {
            name: String,
            size_m: Option<[f64; 3]>,
        }
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct D {
            a: i64,
            b: toml::Table,
            objects: Vec<O>,
        }
        let e = parse::<D>(DOC).unwrap_err();
        assert_eq!(e.key, "objects[1].size_m");
        assert!(e.message.contains("invalid length 2"), "{}", e.message);
        assert!(e.message.ends_with("(line 10)"), "{}", e.message);
    }
}
