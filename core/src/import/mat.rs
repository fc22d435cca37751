//! A reader for MATLAB MAT v5 files (the level-5 format of MATLAB 5 to 7.2, as the NaveGo
//! datasets use): compressed elements, numeric arrays of every storage type (returned as f64,
//! column-major), char arrays, and structures (1x1 or arrays, fields in order). Sparse, cell
//! and object arrays are reported as unsupported rather than misread.

use std::io::Read;

/// A value in a MAT file.
#[derive(Clone, Debug, PartialEq)]
pub enum MatValue {
    /// A numeric (or logical) array: dimensions and the real part, column-major.
    Numeric {
        /// Dimensions.
        dims: Vec<usize>,
        /// Values, column-major.
        data: Vec<f64>,
    },
    /// A char array.
    Char(String),
    /// A structure (for a struct array, the fields of its first element).
    Struct(Vec<(String, MatValue)>),
    /// A class this reader does not decode (cell, sparse, object, function handle).
    Unsupported(&'static str),
}

/// Errors reading a MAT file; `at` is the byte offset in the (decompressed) element.
#[derive(Debug, thiserror::Error)]
pub enum MatError {
    /// I/O.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// Not a level-5 MAT file.
    #[error("not a MAT v5 file ({0})")]
    NotMat5(&'static str),
    /// Malformed content.
    #[error("malformed MAT data at byte {at}: {what}")]
    Malformed {
        /// Offset.
        at: usize,
        /// What.
        what: String,
    },
}

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;

struct Cursor<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Cursor<'a> {
    fn err(&self, what: impl Into<String>) -> MatError {
        MatError::Malformed {
            at: self.i,
            what: what.into(),
        }
    }
    fn u32(&mut self) -> Result<u32, MatError> {
        let v = self
            .b
            .get(self.i..self.i + 4)
            .ok_or_else(|| self.err("unexpected end"))?;
        self.i += 4;
        Ok(u32::from_le_bytes(v.try_into().expect("4")))
    }
    /// The next element: (type, data). Handles the small-element form and the 8-byte padding.
    fn element(&mut self) -> Result<(u32, &'a [u8]), MatError> {
        let first = self.u32()?;
        if first >> 16 != 0 {
            // Small data element: size in the upper half, data in the next 4 bytes.
            let (ty, n) = (first & 0xffff, (first >> 16) as usize);
            if n > 4 {
                return Err(self.err(format!("a small element of {n} bytes (at most 4)")));
            }
            let d = self
                .b
                .get(self.i..self.i + n)
                .ok_or_else(|| self.err("small element past the end"))?;
            self.i += 4;
            return Ok((ty, d));
        }
        let n = self.u32()? as usize;
        let d = self
            .b
            .get(self.i..self.i + n)
            .ok_or_else(|| self.err(format!("element of {n} bytes past the end")))?;
        self.i += n;
        if first != MI_COMPRESSED {
            self.i = self.i.div_ceil(8) * 8;
        }
        Ok((first, d))
    }
}

fn numbers(ty: u32, d: &[u8], at: usize) -> Result<Vec<f64>, MatError> {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            d.chunks_exact($n)
                .map(|c| <$t>::from_le_bytes(c.try_into().expect("size")) as f64)
                .collect()
        };
    }
    Ok(match ty {
        MI_INT8 => d.iter().map(|&x| x as i8 as f64).collect(),
        MI_UINT8 => d.iter().map(|&x| x as f64).collect(),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        other => {
            return Err(MatError::Malformed {
                at,
                what: format!("numeric data of type {other}"),
            });
        }
    })
}

/// Deepest nesting of structures accepted (a crafted file must not exhaust the stack).
pub const MAX_DEPTH: usize = 16;
/// Largest decompressed size of one compressed element [bytes].
pub const MAX_DECOMPRESSED: u64 = 1 << 30;

fn matrix(body: &[u8], depth: usize) -> Result<(String, MatValue), MatError> {
    let mut c = Cursor { b: body, i: 0 };
    if depth > MAX_DEPTH {
        return Err(c.err(format!("structures nested deeper than {MAX_DEPTH}")));
    }
    if body.is_empty() {
        return Ok((
            String::new(),
            MatValue::Numeric {
                dims: vec![0, 0],
                data: vec![],
            },
        ));
    }
    let (_, flags) = c.element()?;
    if flags.len() < 8 {
        return Err(c.err("short array flags"));
    }
    let class = flags[0];
    let complex = flags[1] & 0x08 != 0;
    let (_, dims_raw) = c.element()?;
    if dims_raw.len() < 8 || dims_raw.len() % 4 != 0 {
        return Err(c.err(format!(
            "{} bytes of dimensions (at least two 4-byte dimensions)",
            dims_raw.len()
        )));
    }
    let mut dims = Vec::new();
    for x in dims_raw.chunks_exact(4) {
        let d = i32::from_le_bytes(x.try_into().expect("4"));
        if d < 0 {
            return Err(c.err(format!("a negative dimension {d}")));
        }
        dims.push(d as usize);
    }
    let count = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| c.err(format!("dimensions {dims:?} overflow")))?;
    let (_, name_raw) = c.element()?;
    let name = crate::policy::clip(&String::from_utf8_lossy(name_raw)).into_owned();
    let value = match class {
        // Numeric and logical classes: double, single, int8..uint64.
        6..=15 => {
            let at = c.i;
            let (ty, re) = c.element()?;
            if complex {
                let _ = c.element()?;
            }
            let data = numbers(ty, re, at)?;
            if data.len() != count {
                return Err(MatError::Malformed {
                    at,
                    what: format!(
                        "{}dimensions {dims:?} ({count} values) but {} values of data",
                        if name.is_empty() {
                            String::new()
                        } else {
                            format!("variable `{name}`: ")
                        },
                        data.len()
                    ),
                });
            }
            MatValue::Numeric { dims, data }
        }
        4 => {
            let (ty, d) = c.element()?;
            let s = match ty {
                MI_UTF8 | MI_INT8 | MI_UINT8 => String::from_utf8_lossy(d).into_owned(),
                MI_UTF16 | MI_UINT16 => {
                    let u: Vec<u16> = d
                        .chunks_exact(2)
                        .map(|x| u16::from_le_bytes([x[0], x[1]]))
                        .collect();
                    String::from_utf16_lossy(&u)
                }
                _ => return Err(c.err(format!("char data of type {ty}"))),
            };
            MatValue::Char(s)
        }
        2 => {
            let (_, len_raw) = c.element()?;
            let len = u32::from_le_bytes(
                len_raw
                    .get(..4)
                    .ok_or_else(|| c.err("field name length"))?
                    .try_into()
                    .expect("4"),
            ) as usize;
            let (_, names_raw) = c.element()?;
            if len == 0 {
                return Err(c.err("field name length 0"));
            }
            let names: Vec<String> = names_raw
                .chunks(len)
                .map(|n| {
                    String::from_utf8_lossy(n.split(|&b| b == 0).next().unwrap_or(&[])).into_owned()
                })
                .collect();
            let count = count.max(1);
            let mut fields = Vec::new();
            for k in 0..count {
                for n in &names {
                    let (ty, d) = c.element()?;
                    if ty != MI_MATRIX {
                        return Err(c.err(format!("field `{n}` is not a matrix element")));
                    }
                    let (_, v) = matrix(d, depth + 1).map_err(|e| match e {
                        MatError::Malformed { at, what } => MatError::Malformed {
                            at,
                            what: format!("field `{}`: {what}", crate::policy::clip(n)),
                        },
                        other => other,
                    })?;
                    if k == 0 {
                        fields.push((n.clone(), v));
                    }
                }
            }
            MatValue::Struct(fields)
        }
        1 => MatValue::Unsupported("cell array"),
        3 => MatValue::Unsupported("object"),
        5 => MatValue::Unsupported("sparse array"),
        _ => MatValue::Unsupported("unknown class"),
    };
    Ok((name, value))
}

/// Read every top-level variable of a MAT v5 file.
pub fn read_mat<R: Read>(mut r: R) -> Result<Vec<(String, MatValue)>, MatError> {
    let mut bytes = Vec::new();
    r.read_to_end(&mut bytes)?;
    if bytes.len() < 128 {
        return Err(MatError::NotMat5("shorter than the 128-byte header"));
    }
    if &bytes[126..128] != b"IM" {
        return Err(MatError::NotMat5(
            "not little-endian level 5 (no IM marker)",
        ));
    }
    let mut out = Vec::new();
    let mut c = Cursor { b: &bytes, i: 128 };
    while c.i + 8 <= bytes.len() {
        let (ty, d) = c.element()?;
        match ty {
            MI_COMPRESSED => {
                let at = c.i;
                let mut plain = Vec::new();
                flate2::read::ZlibDecoder::new(d)
                    .take(MAX_DECOMPRESSED + 1)
                    .read_to_end(&mut plain)
                    .map_err(|e| MatError::Malformed {
                        at,
                        what: format!("a compressed element does not decompress: {e}"),
                    })?;
                if plain.len() as u64 > MAX_DECOMPRESSED {
                    return Err(MatError::Malformed {
                        at,
                        what: format!("a compressed element of more than {MAX_DECOMPRESSED} bytes"),
                    });
                }
                let mut inner = Cursor { b: &plain, i: 0 };
                let (ty, d) = inner.element()?;
                if ty == MI_MATRIX {
                    out.push(matrix(d, 0)?);
                }
            }
            MI_MATRIX => out.push(matrix(d, 0)?),
            _ => {}
        }
    }
    Ok(out)
}

impl MatValue {
    /// A field of a structure.
    pub fn field(&self, name: &str) -> Option<&MatValue> {
        match self {
            MatValue::Struct(f) => f.iter().find(|(n, _)| n == name).map(|(_, v)| v),
            _ => None,
        }
    }
    /// The numeric data and dimensions.
    pub fn numeric(&self) -> Option<(&[usize], &[f64])> {
        match self {
            MatValue::Numeric { dims, data } => Some((dims, data)),
            _ => None,
        }
    }
}
