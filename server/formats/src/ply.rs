//! The one PLY parser: the header (format, elements, scalar and list properties, `comment` and
//! `obj_info` lines) and a walk over the body (`ascii`, `binary_little_endian`,
//! `binary_big_endian`) that hands every item of every element, in file order, to the caller as
//! its scalar values and list items. `pointcloud_read::read_ply` (the vertices as a cloud) and
//! `boothcap-scan`'s mesh reader (vertices and faces) are built on it; each picks the properties
//! it needs by name from the header and reads them off the items.
//!
//! Bounds: a header can claim any count, so nothing is allocated from a count ([`Ply::capacity`]
//! is an element's count bounded by what the body's bytes can hold); a list of more than
//! [`MAX_LIST_ITEMS`] items is refused, and so is an item of an element without properties (it
//! would take no bytes). Errors name the header line, or the element and item (counted
//! from 1), and what was wrong.
//!
//! Values are handed over as `f64`, which holds every PLY scalar type exactly.

use thiserror::Error;

/// Most items of one list (a polygon's corners; the lists other tools write are far shorter).
pub const MAX_LIST_ITEMS: usize = 1_000_000;

/// Why a PLY file could not be read.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum PlyError {
    /// In the header, at line `line` (counted from 1).
    #[error("header, line {line}: {reason}")]
    Header { line: usize, reason: String },
    /// In the body, at item `item` (counted from 1) of the element called `element`.
    #[error("data, {element} {item}: {reason}")]
    Data {
        element: String,
        item: usize,
        reason: String,
    },
}

/// A scalar type of a PLY property, or of a PCD field (which also has 8-byte integers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    /// Bytes of one value.
    pub fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    /// The type a PLY header names (`uchar` or `uint8`, ...; PLY has no 8-byte integers).
    pub fn from_ply_name(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// Whether the type is an integer type (what a list's count must be).
    pub fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Decodes one value from the first `size()` bytes of `b` (the caller has checked there are
    /// that many).
    pub(crate) fn decode(self, b: &[u8], little_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if little_endian {
                    <$t>::from_le_bytes(a) as f64
                } else {
                    <$t>::from_be_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => num!(i8, 1),
            Scalar::U8 => num!(u8, 1),
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::I64 => num!(i64, 8),
            Scalar::U64 => num!(u64, 8),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }
}

/// Parses a number as C's `strtod` would for PCD/PLY files, including `nan` and `inf`.
pub(crate) fn parse_number(word: &str) -> Option<f64> {
    word.parse::<f64>().ok().or_else(|| {
        match word.to_ascii_lowercase().trim_start_matches(['+', '-']) {
            "nan" | "-nan" => Some(f64::NAN),
            "inf" | "infinity" => Some(f64::INFINITY),
            _ => None,
        }
    })
}

/// How the body is stored (the header's `format` line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// What a property holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PropertyKind {
    Scalar(Scalar),
    /// A count of type `count`, then that many items of type `item`.
    List {
        count: Scalar,
        item: Scalar,
    },
}

/// One property of an element.
#[derive(Clone, Debug, PartialEq)]
pub struct Property {
    pub name: String,
    pub kind: PropertyKind,
}

/// One element of the header: its name, the number of items the header claims (not checked
/// against the body until it is walked) and its properties in file order.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    pub name: String,
    pub count: usize,
    pub properties: Vec<Property>,
    /// The header line of its `element` line (for the caller's errors about it).
    pub line: usize,
}

impl Element {
    /// The index and type of the first scalar property called `name`.
    pub fn scalar(&self, name: &str) -> Option<(usize, Scalar)> {
        self.properties
            .iter()
            .enumerate()
            .find_map(|(i, p)| match p.kind {
                PropertyKind::Scalar(s) if p.name == name => Some((i, s)),
                _ => None,
            })
    }

    /// The index of the first list property called one of `names`.
    pub fn list(&self, names: &[&str]) -> Option<usize> {
        self.properties.iter().position(|p| {
            matches!(p.kind, PropertyKind::List { .. }) && names.contains(&p.name.as_str())
        })
    }

    /// The fewest bytes an item can take in the body (at least 1: the walk refuses items of an
    /// element without properties).
    fn min_item_bytes(&self, encoding: Encoding) -> usize {
        let bytes = match encoding {
            // A character and a separator (a space or the line break) per value.
            Encoding::Ascii => 2 * self.properties.len(),
            Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => self
                .properties
                .iter()
                .map(|p| match p.kind {
                    PropertyKind::Scalar(s) => s.size(),
                    PropertyKind::List { count, .. } => count.size(),
                })
                .sum(),
        };
        bytes.max(1)
    }
}

/// A parsed PLY header over the file's body.
#[derive(Clone, Debug)]
pub struct Ply<'a> {
    pub encoding: Encoding,
    /// In file order, which is the body's order.
    pub elements: Vec<Element>,
    /// The text of each `comment` line, in order.
    pub comments: Vec<String>,
    /// The text of each `obj_info` line, in order.
    pub obj_info: Vec<String>,
    /// The number of header lines, `end_header` the last.
    pub header_lines: usize,
    body: &'a [u8],
}

/// One item of an element as the walk hands it over.
#[derive(Clone, Copy, Debug)]
pub struct Item<'a> {
    /// The element's index in [`Ply::elements`].
    pub element: usize,
    /// The item's index in its element, from 0.
    pub index: usize,
    values: &'a [f64],
    /// Per property, where its values start in `values` and how many there are.
    spans: &'a [(usize, usize)],
}

impl Item<'_> {
    /// The value of scalar property `property` (a list property gives its first item, or NaN
    /// when it is empty or there is no such property).
    pub fn scalar(&self, property: usize) -> f64 {
        self.list(property).first().copied().unwrap_or(f64::NAN)
    }

    /// The items of list property `property` (a scalar property gives its one value; no such
    /// property gives none).
    pub fn list(&self, property: usize) -> &[f64] {
        self.spans
            .get(property)
            .and_then(|&(start, n)| self.values.get(start..start + n))
            .unwrap_or(&[])
    }
}

/// Parses the header of a PLY file; the body is read by [`Ply::walk`].
pub fn parse(bytes: &[u8]) -> Result<Ply<'_>, PlyError> {
    let herr = |line: usize, reason: String| PlyError::Header { line, reason };
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut comments = Vec::new();
    let mut obj_info = Vec::new();
    let mut pos = 0;
    let mut n = 0;
    loop {
        if pos >= bytes.len() {
            return Err(herr(
                n,
                "the header never ends (no end_header line)".to_owned(),
            ));
        }
        n += 1;
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| herr(n, "the header is not text".to_owned()))?
            .trim_end_matches('\r');
        pos = (end + 1).min(bytes.len());
        let words: Vec<&str> = line.split_whitespace().collect();
        if n == 1 {
            if words != ["ply"] {
                return Err(herr(1, "the first line must be \"ply\"".to_owned()));
            }
            continue;
        }
        // The text after the keyword, for comments.
        let rest = || {
            line.trim_start()
                .split_once(char::is_whitespace)
                .map_or("", |(_, r)| r.trim())
                .to_owned()
        };
        match words.as_slice() {
            [] => {}
            ["end_header"] => break,
            ["comment", ..] => comments.push(rest()),
            ["obj_info", ..] => obj_info.push(rest()),
            ["format", e, version] => {
                if encoding.is_some() {
                    return Err(herr(n, "a second format line".to_owned()));
                }
                if *version != "1.0" {
                    return Err(herr(
                        n,
                        format!("format version {version}: only 1.0 exists"),
                    ));
                }
                encoding = Some(match *e {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => Encoding::BinaryBigEndian,
                    other => return Err(herr(n, format!("unknown format {other:?}"))),
                });
            }
            ["format", ..] => {
                return Err(herr(n, "a format line is `format ENCODING 1.0`".to_owned()));
            }
            ["element", name, count] => elements.push(Element {
                name: (*name).to_owned(),
                count: count.parse().map_err(|_| {
                    herr(n, format!("element count {count:?} is not a whole number"))
                })?,
                properties: Vec::new(),
                line: n,
            }),
            ["element", ..] => {
                return Err(herr(
                    n,
                    "an element line is `element NAME COUNT`".to_owned(),
                ));
            }
            ["property", "list", count, item, name] => {
                let Some(count) = Scalar::from_ply_name(count) else {
                    return Err(herr(n, format!("unknown list count type {count:?}")));
                };
                if !count.is_integer() {
                    return Err(herr(
                        n,
                        format!("list {name}: its count type is not an integer type"),
                    ));
                }
                let Some(item) = Scalar::from_ply_name(item) else {
                    return Err(herr(n, format!("unknown property type {item:?}")));
                };
                let Some(el) = elements.last_mut() else {
                    return Err(herr(n, "a property before any element".to_owned()));
                };
                el.properties.push(Property {
                    name: (*name).to_owned(),
                    kind: PropertyKind::List { count, item },
                });
            }
            ["property", ty, name] if *ty != "list" => {
                let Some(s) = Scalar::from_ply_name(ty) else {
                    return Err(herr(n, format!("unknown property type {ty:?}")));
                };
                let Some(el) = elements.last_mut() else {
                    return Err(herr(n, "a property before any element".to_owned()));
                };
                el.properties.push(Property {
                    name: (*name).to_owned(),
                    kind: PropertyKind::Scalar(s),
                });
            }
            ["property", ..] => {
                return Err(herr(
                    n,
                    "a property line is `property TYPE NAME` or `property list COUNT_TYPE \
                     ITEM_TYPE NAME`"
                        .to_owned(),
                ));
            }
            _ => return Err(herr(n, format!("cannot read header line {line:?}"))),
        }
    }
    let Some(encoding) = encoding else {
        return Err(herr(n, "no format line".to_owned()));
    };
    Ok(Ply {
        encoding,
        elements,
        comments,
        obj_info,
        header_lines: n,
        body: &bytes[pos..],
    })
}

impl Ply<'_> {
    /// The index of the first element called `name`.
    pub fn element(&self, name: &str) -> Option<usize> {
        self.elements.iter().position(|e| e.name == name)
    }

    /// The bytes after the header.
    pub fn body_len(&self) -> usize {
        self.body.len()
    }

    /// Element `element`'s count, bounded by the items the body could hold: what to reserve
    /// for it (a header may claim billions of items in a file of a few bytes).
    pub fn capacity(&self, element: usize) -> usize {
        self.elements.get(element).map_or(0, |e| {
            let min = e.min_item_bytes(self.encoding);
            let fit = match self.encoding {
                // The last row may lack its line break.
                Encoding::Ascii => (self.body.len() + 1) / min,
                Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => self.body.len() / min,
            };
            e.count.min(fit)
        })
    }

    /// Walks the body, handing every item of every element to `visit` in file order. An error
    /// `visit` returns is reported as the item's.
    pub fn walk(&self, visit: impl FnMut(&Item<'_>) -> Result<(), String>) -> Result<(), PlyError> {
        self.walk_first(self.elements.len(), visit)
    }

    /// [`walk`](Self::walk) over the first `elements` elements only, for a caller that needs
    /// nothing after them (the rest of the body is then not read, nor checked).
    pub fn walk_first(
        &self,
        elements: usize,
        mut visit: impl FnMut(&Item<'_>) -> Result<(), String>,
    ) -> Result<(), PlyError> {
        // One item's values and spans, reused: they never hold more than one item.
        let mut values = Vec::new();
        let mut spans = Vec::new();
        let mut body = Body::new(self.body, self.encoding);
        for (ei, element) in self.elements.iter().enumerate().take(elements) {
            for index in 0..element.count {
                let derr = |reason: String| PlyError::Data {
                    element: element.name.clone(),
                    item: index + 1,
                    reason,
                };
                if element.properties.is_empty() {
                    // Its items would take no bytes: a claimed count of billions would loop on
                    // nothing.
                    return Err(derr(format!(
                        "the header claims {} items of an element without properties",
                        element.count
                    )));
                }
                values.clear();
                spans.clear();
                body.item(element, index, &mut values, &mut spans)
                    .map_err(derr)?;
                visit(&Item {
                    element: ei,
                    index,
                    values: &values,
                    spans: &spans,
                })
                .map_err(derr)?;
            }
        }
        Ok(())
    }
}

/// The checked length of a list whose count was read as `n`.
fn list_len(n: f64, name: &str) -> Result<usize, String> {
    if !(n >= 0.0 && n.fract() == 0.0) {
        return Err(format!("list {name}: a count of {n}"));
    }
    if n > MAX_LIST_ITEMS as f64 {
        return Err(format!(
            "list {name}: a list of {n} items (at most {MAX_LIST_ITEMS})"
        ));
    }
    Ok(n as usize)
}

/// A reading position in the body.
enum Body<'a> {
    Ascii {
        body: &'a [u8],
        pos: usize,
    },
    Binary {
        body: &'a [u8],
        pos: usize,
        little_endian: bool,
    },
}

impl<'a> Body<'a> {
    fn new(body: &'a [u8], encoding: Encoding) -> Self {
        match encoding {
            Encoding::Ascii => Body::Ascii { body, pos: 0 },
            Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => Body::Binary {
                body,
                pos: 0,
                little_endian: encoding == Encoding::BinaryLittleEndian,
            },
        }
    }

    /// Reads item `index` of `element` into `values` and `spans`.
    fn item(
        &mut self,
        element: &Element,
        index: usize,
        values: &mut Vec<f64>,
        spans: &mut Vec<(usize, usize)>,
    ) -> Result<(), String> {
        match self {
            Body::Ascii { body, pos } => {
                let line = next_line(body, pos)
                    .ok_or_else(|| {
                        format!(
                            "only {index} {} rows, the header says {}",
                            element.name, element.count
                        )
                    })?
                    .map_err(|_| "the ascii data is not text".to_owned())?;
                let mut words = line.split_ascii_whitespace();
                let mut word = |name: &str| {
                    words.next().ok_or_else(|| {
                        format!("fewer values than the properties need (none for {name})")
                    })
                };
                for p in &element.properties {
                    let number = |w: &str| {
                        parse_number(w)
                            .ok_or_else(|| format!("property {}: {w:?} is not a number", p.name))
                    };
                    match p.kind {
                        PropertyKind::Scalar(_) => {
                            spans.push((values.len(), 1));
                            values.push(number(word(&p.name)?)?);
                        }
                        PropertyKind::List { .. } => {
                            let n = list_len(number(word(&p.name)?)?, &p.name)?;
                            spans.push((values.len(), n));
                            for _ in 0..n {
                                values.push(number(word(&p.name)?)?);
                            }
                        }
                    }
                }
                if let Some(extra) = words.next() {
                    return Err(format!(
                        "more values than the properties take ({extra:?} is left over)"
                    ));
                }
                Ok(())
            }
            Body::Binary {
                body,
                pos,
                little_endian,
            } => {
                let (body, little_endian) = (*body, *little_endian);
                let truncated = |name: &str| {
                    format!(
                        "the binary data ends after {} bytes, in property {name} (the header \
                         claims {} {} items)",
                        body.len(),
                        element.count,
                        element.name
                    )
                };
                let mut read = |s: Scalar, name: &str| {
                    let b = body
                        .get(*pos..*pos + s.size())
                        .ok_or_else(|| truncated(name))?;
                    *pos += s.size();
                    Ok::<f64, String>(s.decode(b, little_endian))
                };
                for p in &element.properties {
                    match p.kind {
                        PropertyKind::Scalar(s) => {
                            spans.push((values.len(), 1));
                            values.push(read(s, &p.name)?);
                        }
                        PropertyKind::List { count, item } => {
                            let n = list_len(read(count, &p.name)?, &p.name)?;
                            spans.push((values.len(), n));
                            for _ in 0..n {
                                values.push(read(item, &p.name)?);
                            }
                        }
                    }
                }
                Ok(())
            }
        }
    }
}

/// The next line of ASCII data that is not blank (`Err` when it is not text), `pos` moved past
/// it; `None` at the end.
fn next_line<'a>(body: &'a [u8], pos: &mut usize) -> Option<Result<&'a str, ()>> {
    while *pos < body.len() {
        let end = body[*pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(body.len(), |i| *pos + i);
        let line = &body[*pos..end];
        *pos = end + 1;
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        return Some(std::str::from_utf8(line).map_err(|_| ()));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One item as the tests see it: its element's name, its index and its values per property.
    type Seen = (String, usize, Vec<Vec<f64>>);

    /// Every item of a file.
    fn items(bytes: &[u8]) -> Result<Vec<Seen>, PlyError> {
        let ply = parse(bytes)?;
        let mut out = Vec::new();
        ply.walk(|item| {
            let e = &ply.elements[item.element];
            let values = (0..e.properties.len())
                .map(|p| item.list(p).to_vec())
                .collect();
            out.push((e.name.clone(), item.index, values));
            Ok(())
        })?;
        Ok(out)
    }

    #[test]
    fn header_names_elements_properties_comments_and_obj_info() {
        let bytes =
            b"ply\r\nformat ascii 1.0\r\ncomment made by  a test \r\nobj_info scanner 7\r\n\
            element camera 1\r\nproperty float f\r\nelement vertex 2\r\nproperty double x\r\n\
            property uchar red\r\nproperty list uchar int extra\r\nelement face 0\r\n\
            property list uint8 uint32 vertex_indices\r\nend_header\r\n525\r\n1 2 1 7\r\n\
            3 4 0\r\n";
        let ply = parse(bytes).expect("header");
        assert_eq!(ply.encoding, Encoding::Ascii);
        assert_eq!(ply.comments, vec!["made by  a test".to_owned()]);
        assert_eq!(ply.obj_info, vec!["scanner 7".to_owned()]);
        assert_eq!(ply.header_lines, 13);
        let names: Vec<_> = ply.elements.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["camera", "vertex", "face"]);
        let vertex = &ply.elements[1];
        assert_eq!((vertex.count, vertex.line), (2, 7));
        assert_eq!(vertex.scalar("red"), Some((1, Scalar::U8)));
        assert_eq!(vertex.scalar("extra"), None, "a list is not a scalar");
        assert_eq!(vertex.list(&["extra"]), Some(2));
        assert_eq!(
            ply.elements[2].properties[0].kind,
            PropertyKind::List {
                count: Scalar::U8,
                item: Scalar::U32
            }
        );
        assert_eq!(ply.element("face"), Some(2));
        assert_eq!(
            items(bytes).expect("body"),
            vec![
                ("camera".to_owned(), 0, vec![vec![525.0]]),
                (
                    "vertex".to_owned(),
                    0,
                    vec![vec![1.0], vec![2.0], vec![7.0]]
                ),
                ("vertex".to_owned(), 1, vec![vec![3.0], vec![4.0], vec![]]),
            ]
        );
    }

    fn binary_header(format: &str) -> String {
        format!(
            "ply\nformat {format} 1.0\nelement vertex 2\nproperty short a\n\
             property list uchar ushort l\nproperty double d\nelement tail 1\n\
             property char c\nend_header\n"
        )
    }

    /// The same file little- and big-endian: two vertices with a list each, then a tail.
    fn binary_files() -> (Vec<u8>, Vec<u8>) {
        let mut le = binary_header("binary_little_endian").into_bytes();
        let mut be = binary_header("binary_big_endian").into_bytes();
        for (a, l, d) in [(-3i16, vec![1u16, 65535], 0.5f64), (7, vec![], -2.25)] {
            le.extend_from_slice(&a.to_le_bytes());
            be.extend_from_slice(&a.to_be_bytes());
            le.push(l.len() as u8);
            be.push(l.len() as u8);
            for v in &l {
                le.extend_from_slice(&v.to_le_bytes());
                be.extend_from_slice(&v.to_be_bytes());
            }
            le.extend_from_slice(&d.to_le_bytes());
            be.extend_from_slice(&d.to_be_bytes());
        }
        le.push(0xfe);
        be.push(0xfe);
        (le, be)
    }

    #[test]
    fn binary_bodies_of_either_byte_order_walk_alike() {
        let header = binary_header;
        let (le, be) = binary_files();
        let expect = vec![
            (
                "vertex".to_owned(),
                0,
                vec![vec![-3.0], vec![1.0, 65535.0], vec![0.5]],
            ),
            ("vertex".to_owned(), 1, vec![vec![7.0], vec![], vec![-2.25]]),
            ("tail".to_owned(), 0, vec![vec![-2.0]]),
        ];
        assert_eq!(items(&le).expect("le"), expect);
        assert_eq!(items(&be).expect("be"), expect);
        // Walking the first element only leaves the rest unread, even when it is cut short.
        let ply = parse(&le[..le.len() - 1]).expect("header");
        let mut seen = 0;
        ply.walk_first(1, |_| {
            seen += 1;
            Ok(())
        })
        .expect("the vertices are whole");
        assert_eq!(seen, 2);
        let err = ply.walk(|_| Ok(())).expect_err("the tail is cut off");
        assert_eq!(
            err,
            PlyError::Data {
                element: "tail".to_owned(),
                item: 1,
                reason: format!(
                    "the binary data ends after {} bytes, in property c (the header claims 1 \
                     tail items)",
                    le.len() - 1 - header("binary_little_endian").len()
                ),
            }
        );
    }

    #[test]
    fn every_cut_of_the_body_is_an_error_and_no_byte_panics() {
        let (le, be) = binary_files();
        let header_len = binary_header("binary_big_endian").len();
        for bytes in [&le, &be] {
            let cut_errors = (header_len..bytes.len())
                .filter(|&n| items(&bytes[..n]).is_err())
                .count();
            assert_eq!(
                cut_errors,
                bytes.len() - header_len,
                "every cut body is refused"
            );
            // Any value in any body byte: items or an error (a list count of up to 255 ushorts
            // runs past the end), never a panic.
            let mut refused = 0;
            for at in header_len..bytes.len() {
                for v in [0x00, 0x7f, 0x80, 0xff] {
                    let mut b = bytes.clone();
                    b[at] = v;
                    refused += usize::from(items(&b).is_err());
                }
            }
            assert!(
                refused > 0 && refused < 4 * (bytes.len() - header_len),
                "{refused}"
            );
        }
    }

    #[test]
    fn claimed_counts_allocate_nothing_the_body_cannot_hold() {
        // 4 billion vertices claimed, 2 in the file.
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\n\
            property float x\nproperty float y\nproperty float z\nend_header\n"
            .to_vec();
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let ply = parse(&b).expect("header");
        assert_eq!(ply.elements[0].count, 4_000_000_000);
        assert_eq!(ply.body_len(), 24);
        assert_eq!(ply.capacity(0), 2, "24 bytes hold 2 vertices of 12");
        let mut xs = Vec::new();
        let err = ply
            .walk(|item| {
                xs.push(item.scalar(0));
                Ok(())
            })
            .expect_err("truncated")
            .to_string();
        assert_eq!(xs, vec![1.0, 4.0]);
        assert_eq!(
            err,
            "data, vertex 3: the binary data ends after 24 bytes, in property x (the header \
             claims 4000000000 vertex items)"
        );
        // The same in ASCII: the rows run out.
        let a = b"ply\nformat ascii 1.0\nelement vertex 4000000000\nproperty float x\n\
            end_header\n1\n2\n";
        let ply = parse(a).expect("header");
        assert_eq!(ply.capacity(0), 2);
        let err = ply.walk(|_| Ok(())).expect_err("short").to_string();
        assert_eq!(
            err,
            "data, vertex 3: only 2 vertex rows, the header says 4000000000"
        );
        // A list claiming 4 billion items is refused before any is read.
        let mut l = b"ply\nformat binary_big_endian 1.0\nelement face 1\n\
            property list uint int vertex_indices\nend_header\n"
            .to_vec();
        l.extend_from_slice(&4_000_000_000u32.to_be_bytes());
        let err = items(&l).expect_err("absurd list").to_string();
        assert_eq!(
            err,
            "data, face 1: list vertex_indices: a list of 4000000000 items (at most 1000000)"
        );
        // A signed count below zero.
        let mut neg = b"ply\nformat binary_little_endian 1.0\nelement face 1\n\
            property list char int vertex_indices\nend_header\n"
            .to_vec();
        neg.push(0xff);
        let err = items(&neg).expect_err("negative").to_string();
        assert_eq!(err, "data, face 1: list vertex_indices: a count of -1");
    }

    #[test]
    fn bad_headers_and_bodies_name_the_line_or_item() {
        let check = |bytes: &[u8], expect: &str| {
            let err = items(bytes).expect_err("bad").to_string();
            assert_eq!(err, expect);
        };
        check(b"plyx\n", "header, line 1: the first line must be \"ply\"");
        check(
            b"ply\nformat ascii 1.0\nelement vertex 1\n",
            "header, line 3: the header never ends (no end_header line)",
        );
        check(
            b"ply\nelement vertex 1\nproperty float x\nend_header\n1\n",
            "header, line 4: no format line",
        );
        check(
            b"ply\nformat ascii 2.0\nend_header\n",
            "header, line 2: format version 2.0: only 1.0 exists",
        );
        check(
            b"ply\nformat ascii 1.0\nformat ascii 1.0\nend_header\n",
            "header, line 3: a second format line",
        );
        check(
            b"ply\nformat ascii 1.0\nelement vertex -1\nend_header\n",
            "header, line 3: element count \"-1\" is not a whole number",
        );
        check(
            b"ply\nformat ascii 1.0\nproperty float x\nend_header\n",
            "header, line 3: a property before any element",
        );
        check(
            b"ply\nformat ascii 1.0\nelement face 1\nproperty list float int v\nend_header\n",
            "header, line 4: list v: its count type is not an integer type",
        );
        check(
            b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int\nend_header\n",
            "header, line 4: a property line is `property TYPE NAME` or `property list \
             COUNT_TYPE ITEM_TYPE NAME`",
        );
        check(
            b"ply\nformat ascii 1.0\nelement empty 5\nelement vertex 0\nproperty float x\n\
              end_header\n",
            "data, empty 1: the header claims 5 items of an element without properties",
        );
        check(
            b"ply\nformat ascii 1.0\nbanana\nend_header\n",
            "header, line 3: cannot read header line \"banana\"",
        );
        check(
            b"ply\nformat ascii 1.0\nelement v 2\nproperty float x\nproperty int y\n\
              end_header\n1 2\n3 y\n",
            "data, v 2: property y: \"y\" is not a number",
        );
        check(
            b"ply\nformat ascii 1.0\nelement v 1\nproperty float x\nproperty int y\n\
              end_header\n1\n",
            "data, v 1: fewer values than the properties need (none for y)",
        );
        check(
            b"ply\nformat ascii 1.0\nelement v 1\nproperty float x\nend_header\n1 2\n",
            "data, v 1: more values than the properties take (\"2\" is left over)",
        );
        check(
            b"ply\nformat ascii 1.0\nelement f 1\nproperty list uchar int l\nend_header\n\
              2.5 1 2\n",
            "data, f 1: list l: a count of 2.5",
        );
        check(
            b"ply\nformat ascii 1.0\nelement v 1\nproperty float x\nend_header\n\xff\n",
            "data, v 1: the ascii data is not text",
        );
        // An error of the caller's is reported as the item's.
        let ply =
            parse(b"ply\nformat ascii 1.0\nelement v 2\nproperty float x\nend_header\n1\n-1\n")
                .expect("header");
        let err = ply
            .walk(|item| {
                if item.scalar(0) < 0.0 {
                    Err("negative".to_owned())
                } else {
                    Ok(())
                }
            })
            .expect_err("the caller refuses");
        assert_eq!(err.to_string(), "data, v 2: negative");
    }
}
