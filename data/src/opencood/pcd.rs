// Ours, not pcd-rs 0.13: it lacks headers without VERSION, HEIGHT or POINTS and lower-case TYPE letters (we read them) and never refuses POINTS != WIDTH x HEIGHT; it does read binary_compressed, which we reject.
//! Point-cloud files of the dataset layout: PCD (PCL's format, v0.7) and `.bin`
//! (float32 x, y, z, intensity records, V2X-Real's `load_lidar_bin`).
//!
//! Reading accepts `DATA ascii` and `DATA binary` (little-endian), fields in any
//! order with any numeric `TYPE`/`SIZE` (F 4/8, I and U 1/2/4/8), extra fields
//! (`ring`, `rgb`, ...) skipped; `x`, `y`, `z` are required, `intensity` (or `i`) is
//! read when present. Points whose x, y or z is not finite are dropped (as
//! `load_lidar_bin` drops NaN rows). `DATA binary_compressed` is rejected with a
//! message, as are headers that disagree with the data that follows. Writing gives
//! binary PCD with `FIELDS x y z intensity`, `TYPE F F F F`.

/// The points of one file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    /// Positions in the sensor frame, metres.
    pub xyz_m: Vec<[f32; 3]>,
    /// Intensity as stored, when the file has it.
    pub intensity: Option<Vec<f32>>,
    /// Points dropped because x, y or z was not finite.
    pub skipped_non_finite: usize,
}

/// Why a cloud file cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PcdError {
    /// The header has no `DATA` line.
    #[error("PCD header has no DATA line")]
    NoDataLine,
    /// A header line that cannot be read.
    #[error("PCD header: bad {key} `{value}`: {reason}")]
    BadHeader {
        /// The key.
        key: String,
        /// Its value.
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// A required header key is absent.
    #[error("PCD header has no {key} line")]
    MissingHeaderKey {
        /// The key.
        key: &'static str,
    },
    /// FIELDS, SIZE, TYPE and COUNT list different numbers of entries.
    #[error(
        "PCD header: FIELDS has {fields} entries but SIZE {size}, TYPE {types}, COUNT {count}"
    )]
    FieldListLengths {
        /// Entries of FIELDS.
        fields: usize,
        /// Entries of SIZE.
        size: usize,
        /// Entries of TYPE.
        types: usize,
        /// Entries of COUNT.
        count: usize,
    },
    /// x, y or z is absent.
    #[error("PCD has no `{name}` field (FIELDS {})", .fields.join(" "))]
    MissingField {
        /// The field looked for.
        name: &'static str,
        /// The fields present.
        fields: Vec<String>,
    },
    /// A field type or size that is not numeric, or a point field with COUNT > 1.
    #[error(
        "PCD field `{name}` has TYPE {type_code} SIZE {size} COUNT {count}, which cannot be read"
    )]
    UnsupportedField {
        /// The field.
        name: String,
        /// Its TYPE letter.
        type_code: String,
        /// Its SIZE.
        size: usize,
        /// Its COUNT.
        count: usize,
    },
    /// `DATA binary_compressed`.
    #[error(
        "DATA binary_compressed is not supported; convert the file to binary first \
         (PCL: `pcl_convert_pcd_ascii_binary in.pcd out.pcd 1`)"
    )]
    Compressed,
    /// A DATA kind other than ascii, binary, binary_compressed.
    #[error("PCD DATA `{kind}` is not ascii or binary")]
    UnknownDataKind {
        /// The kind.
        kind: String,
    },
    /// POINTS differs from WIDTH x HEIGHT.
    #[error("PCD header says POINTS {points} but WIDTH x HEIGHT = {width} x {height}")]
    PointsMismatch {
        /// POINTS.
        points: usize,
        /// WIDTH.
        width: usize,
        /// HEIGHT.
        height: usize,
    },
    /// Binary data of the wrong length.
    #[error(
        "PCD header and data disagree: POINTS {points} x {point_bytes} bytes per point = \
         {expected} bytes, but {found} bytes of data follow the header"
    )]
    DataSize {
        /// POINTS.
        points: usize,
        /// Bytes per point (sum of SIZE x COUNT).
        point_bytes: usize,
        /// points x point_bytes.
        expected: usize,
        /// Bytes after the header.
        found: usize,
    },
    /// ASCII data with the wrong number of rows.
    #[error("PCD header and data disagree: POINTS {expected} but {found} rows of ASCII data")]
    AsciiRows {
        /// POINTS.
        expected: usize,
        /// Non-empty rows.
        found: usize,
    },
    /// An ASCII row with the wrong number of values.
    #[error("PCD ASCII row {row} has {found} values, the header declares {expected}")]
    AsciiRowLength {
        /// 1-based row of data.
        row: usize,
        /// Values declared per point.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// An ASCII value that is not a number.
    #[error("PCD ASCII row {row}: `{token}` is not a number")]
    AsciiValue {
        /// 1-based row of data.
        row: usize,
        /// The token.
        token: String,
    },
    /// A `.bin` file whose size is not a whole number of 16-byte records.
    #[error(
        ".bin size {len} bytes is not a multiple of 16 (float32 x, y, z, intensity per \
         point): truncated or not this format"
    )]
    BinSize {
        /// File size.
        len: usize,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    F4,
    F8,
    I1,
    I2,
    I4,
    I8,
    U1,
    U2,
    U4,
    U8,
}

impl Scalar {
    fn of(type_code: &str, size: usize) -> Option<Scalar> {
        Some(match (type_code, size) {
            ("F", 4) => Scalar::F4,
            ("F", 8) => Scalar::F8,
            ("I", 1) => Scalar::I1,
            ("I", 2) => Scalar::I2,
            ("I", 4) => Scalar::I4,
            ("I", 8) => Scalar::I8,
            ("U", 1) => Scalar::U1,
            ("U", 2) => Scalar::U2,
            ("U", 4) => Scalar::U4,
            ("U", 8) => Scalar::U8,
            _ => return None,
        })
    }

    /// Little-endian value at the start of `b` (which holds at least its size).
    fn read(self, b: &[u8]) -> f64 {
        let a = |n: usize| -> [u8; 8] {
            let mut out = [0u8; 8];
            out[..n].copy_from_slice(&b[..n]);
            out
        };
        match self {
            Scalar::F4 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F8 => f64::from_le_bytes(a(8)),
            Scalar::I1 => f64::from(b[0] as i8),
            Scalar::I2 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::I4 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::I8 => i64::from_le_bytes(a(8)) as f64,
            Scalar::U1 => f64::from(b[0]),
            Scalar::U2 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::U4 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U8 => u64::from_le_bytes(a(8)) as f64,
        }
    }
}

#[derive(Debug)]
struct Header {
    fields: Vec<String>,
    sizes: Vec<usize>,
    types: Vec<String>,
    counts: Vec<usize>,
    points: usize,
    data: String,
    /// Offset of the first data byte.
    data_start: usize,
}

fn parse_usize(key: &str, value: &str) -> Result<usize, PcdError> {
    value.parse().map_err(|_| PcdError::BadHeader {
        key: key.to_string(),
        value: value.to_string(),
        reason: "not a non-negative integer",
    })
}

fn parse_header(bytes: &[u8]) -> Result<Header, PcdError> {
    let mut fields = None;
    let mut sizes = None;
    let mut types = None;
    let mut counts = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let mut pos = 0;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let line_bytes = &bytes[pos..end];
        let next = (end + 1).min(bytes.len());
        let line = String::from_utf8_lossy(line_bytes);
        let line = line.trim();
        pos = next;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut parts = line.split_whitespace();
        let key = parts.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<String> = parts.map(str::to_string).collect();
        let single = || rest.first().cloned().unwrap_or_default();
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => fields = Some(rest),
            "SIZE" => {
                sizes = Some(
                    rest.iter()
                        .map(|s| parse_usize("SIZE", s))
                        .collect::<Result<_, _>>()?,
                )
            }
            "TYPE" => types = Some(rest.iter().map(|s| s.to_ascii_uppercase()).collect()),
            "COUNT" => {
                counts = Some(
                    rest.iter()
                        .map(|s| parse_usize("COUNT", s))
                        .collect::<Result<_, _>>()?,
                )
            }
            "WIDTH" => width = Some(parse_usize("WIDTH", &single())?),
            "HEIGHT" => height = Some(parse_usize("HEIGHT", &single())?),
            "POINTS" => points = Some(parse_usize("POINTS", &single())?),
            "DATA" => {
                let fields: Vec<String> =
                    fields.ok_or(PcdError::MissingHeaderKey { key: "FIELDS" })?;
                let sizes: Vec<usize> = sizes.ok_or(PcdError::MissingHeaderKey { key: "SIZE" })?;
                let types: Vec<String> = types.ok_or(PcdError::MissingHeaderKey { key: "TYPE" })?;
                let counts: Vec<usize> = counts.unwrap_or_else(|| vec![1; fields.len()]);
                if sizes.len() != fields.len()
                    || types.len() != fields.len()
                    || counts.len() != fields.len()
                {
                    return Err(PcdError::FieldListLengths {
                        fields: fields.len(),
                        size: sizes.len(),
                        types: types.len(),
                        count: counts.len(),
                    });
                }
                let points = match (points, width, height) {
                    (Some(p), Some(w), h) => {
                        let h = h.unwrap_or(1);
                        if w.checked_mul(h) != Some(p) {
                            return Err(PcdError::PointsMismatch {
                                points: p,
                                width: w,
                                height: h,
                            });
                        }
                        p
                    }
                    (Some(p), None, _) => p,
                    (None, Some(w), h) => w.saturating_mul(h.unwrap_or(1)),
                    (None, None, _) => return Err(PcdError::MissingHeaderKey { key: "POINTS" }),
                };
                return Ok(Header {
                    fields,
                    sizes,
                    types,
                    counts,
                    points,
                    data: single().to_ascii_lowercase(),
                    data_start: next,
                });
            }
            _ => {}
        }
    }
    Err(PcdError::NoDataLine)
}

/// Where a field sits in a point: offset in bytes (binary) and in values (ASCII).
#[derive(Debug, Clone, Copy)]
struct Slot {
    byte_offset: usize,
    value_index: usize,
    scalar: Scalar,
}

/// Decodes a PCD file.
pub fn decode_pcd(bytes: &[u8]) -> Result<Cloud, PcdError> {
    let header = parse_header(bytes)?;
    let find = |name: &'static str, aliases: &[&str]| -> Result<Option<Slot>, PcdError> {
        let mut byte_offset = 0;
        let mut value_index = 0;
        for i in 0..header.fields.len() {
            let f = &header.fields[i];
            if f == name || aliases.contains(&f.as_str()) {
                let scalar = Scalar::of(&header.types[i], header.sizes[i]);
                return match scalar {
                    Some(scalar) if header.counts[i] == 1 => Ok(Some(Slot {
                        byte_offset,
                        value_index,
                        scalar,
                    })),
                    _ => Err(PcdError::UnsupportedField {
                        name: f.clone(),
                        type_code: header.types[i].clone(),
                        size: header.sizes[i],
                        count: header.counts[i],
                    }),
                };
            }
            byte_offset += header.sizes[i] * header.counts[i];
            value_index += header.counts[i];
        }
        Ok(None)
    };
    let require = |name: &'static str| -> Result<Slot, PcdError> {
        find(name, &[])?.ok_or_else(|| PcdError::MissingField {
            name,
            fields: header.fields.clone(),
        })
    };
    let slots = [require("x")?, require("y")?, require("z")?];
    let intensity = find("intensity", &["i"])?;
    let point_bytes: usize = header
        .sizes
        .iter()
        .zip(&header.counts)
        .map(|(s, c)| s * c)
        .sum();
    let values_per_point: usize = header.counts.iter().sum();
    let data = &bytes[header.data_start.min(bytes.len())..];

    // POINTS comes from the file: never reserve more than the data can hold.
    let capacity = header.points.min(data.len());
    let mut cloud = Cloud {
        xyz_m: Vec::with_capacity(capacity),
        intensity: intensity.map(|_| Vec::with_capacity(capacity)),
        skipped_non_finite: 0,
    };
    let mut push = |xyz: [f64; 3], i: Option<f64>| {
        if xyz.iter().all(|v| v.is_finite()) {
            cloud.xyz_m.push(xyz.map(|v| v as f32));
            if let (Some(out), Some(i)) = (cloud.intensity.as_mut(), i) {
                out.push(i as f32);
            }
        } else {
            cloud.skipped_non_finite += 1;
        }
    };
    match header.data.as_str() {
        "binary" => {
            let expected = header.points.saturating_mul(point_bytes);
            if data.len() != expected || point_bytes == 0 {
                return Err(PcdError::DataSize {
                    points: header.points,
                    point_bytes,
                    expected,
                    found: data.len(),
                });
            }
            let f4_at = |s: Slot, offset: usize| s.scalar == Scalar::F4 && s.byte_offset == offset;
            let xyz_f4 = f4_at(slots[0], 0) && f4_at(slots[1], 4) && f4_at(slots[2], 8);
            let intensity_f4 = intensity.is_some_and(|s| f4_at(s, 12));
            if xyz_f4 && intensity_f4 && point_bytes == 16 {
                // the layout this module writes: x y z intensity float32
                return decode_bin(data);
            }
            for p in data.chunks_exact(point_bytes) {
                let v = |s: Slot| s.scalar.read(&p[s.byte_offset..]);
                push([v(slots[0]), v(slots[1]), v(slots[2])], intensity.map(v));
            }
        }
        "ascii" => {
            let text = String::from_utf8_lossy(data);
            let rows: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
            if rows.len() != header.points {
                return Err(PcdError::AsciiRows {
                    expected: header.points,
                    found: rows.len(),
                });
            }
            let mut values = Vec::with_capacity(values_per_point);
            for (r, row) in rows.iter().enumerate() {
                values.clear();
                for token in row.split_whitespace() {
                    let v: f64 = token.parse().map_err(|_| PcdError::AsciiValue {
                        row: r + 1,
                        token: token.to_string(),
                    })?;
                    values.push(v);
                }
                if values.len() != values_per_point {
                    return Err(PcdError::AsciiRowLength {
                        row: r + 1,
                        expected: values_per_point,
                        found: values.len(),
                    });
                }
                let v = |s: Slot| values[s.value_index];
                push([v(slots[0]), v(slots[1]), v(slots[2])], intensity.map(v));
            }
        }
        "binary_compressed" => return Err(PcdError::Compressed),
        other => {
            return Err(PcdError::UnknownDataKind {
                kind: other.to_string(),
            })
        }
    }
    Ok(cloud)
}

/// Encodes a binary PCD with `FIELDS x y z intensity` (float32).
///
/// `intensity` has one value per point (zeros are written where it is shorter).
pub fn encode_pcd_binary(xyz_m: &[[f32; 3]], intensity: &[f32]) -> Vec<u8> {
    let n = xyz_m.len();
    let header = format!(
        "# .PCD v0.7 - Point Cloud Data file format\n\
         VERSION 0.7\n\
         FIELDS x y z intensity\n\
         SIZE 4 4 4 4\n\
         TYPE F F F F\n\
         COUNT 1 1 1 1\n\
         WIDTH {n}\n\
         HEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\n\
         POINTS {n}\n\
         DATA binary\n"
    );
    let mut out = Vec::with_capacity(header.len() + 16 * n);
    out.extend_from_slice(header.as_bytes());
    append_records(&mut out, xyz_m, intensity);
    out
}

/// Encodes `.bin` records: float32 x, y, z, intensity, little-endian.
pub fn encode_bin(xyz_m: &[[f32; 3]], intensity: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 * xyz_m.len());
    append_records(&mut out, xyz_m, intensity);
    out
}

fn append_records(out: &mut Vec<u8>, xyz_m: &[[f32; 3]], intensity: &[f32]) {
    for (k, p) in xyz_m.iter().enumerate() {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&intensity.get(k).copied().unwrap_or(0.0).to_le_bytes());
    }
}

/// Decodes a `.bin` file (float32 x, y, z, intensity records).
pub fn decode_bin(bytes: &[u8]) -> Result<Cloud, PcdError> {
    if !bytes.len().is_multiple_of(16) {
        return Err(PcdError::BinSize { len: bytes.len() });
    }
    let n = bytes.len() / 16;
    let mut cloud = Cloud {
        xyz_m: Vec::with_capacity(n),
        intensity: Some(Vec::with_capacity(n)),
        skipped_non_finite: 0,
    };
    let f = |b: &[u8], k: usize| {
        f32::from_le_bytes([b[4 * k], b[4 * k + 1], b[4 * k + 2], b[4 * k + 3]])
    };
    for rec in bytes.chunks_exact(16) {
        let xyz = [f(rec, 0), f(rec, 1), f(rec, 2)];
        if xyz.iter().all(|v| v.is_finite()) {
            cloud.xyz_m.push(xyz);
            if let Some(i) = cloud.intensity.as_mut() {
                i.push(f(rec, 3));
            }
        } else {
            cloud.skipped_non_finite += 1;
        }
    }
    Ok(cloud)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;

    const XYZ: [[f32; 3]; 3] = [[1.0, 2.0, 3.0], [-4.5, 0.25, 1e-3], [100.0, -200.0, 7.5]];
    const INTENSITY: [f32; 3] = [0.1, 0.9, 0.0];

    #[test]
    fn binary_pcd_round_trip() {
        let bytes = encode_pcd_binary(&XYZ, &INTENSITY);
        let cloud = decode_pcd(&bytes).unwrap();
        assert_eq!(cloud.xyz_m, XYZ);
        assert_eq!(cloud.intensity.as_deref(), Some(&INTENSITY[..]));
        assert_eq!(cloud.skipped_non_finite, 0);
    }

    #[test]
    fn empty_cloud_round_trips() {
        let cloud = decode_pcd(&encode_pcd_binary(&[], &[])).unwrap();
        assert!(cloud.xyz_m.is_empty());
        assert!(decode_bin(&encode_bin(&[], &[])).unwrap().xyz_m.is_empty());
    }

    #[test]
    fn bin_round_trip_and_truncation() {
        let bytes = encode_bin(&XYZ, &INTENSITY);
        assert_eq!(bytes.len(), 48);
        let cloud = decode_bin(&bytes).unwrap();
        assert_eq!(cloud.xyz_m, XYZ);
        assert_eq!(cloud.intensity.as_deref(), Some(&INTENSITY[..]));
        assert_eq!(decode_bin(&bytes[..47]), Err(PcdError::BinSize { len: 47 }));
    }

    #[test]
    fn ascii_pcd_with_extra_fields_in_another_order() {
        let text = "# comment\nVERSION .7\nFIELDS intensity x y z ring\nSIZE 1 4 4 8 2\n\
                    TYPE U F F F U\nCOUNT 1 1 1 1 1\nWIDTH 3\nHEIGHT 1\n\
                    VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n\
                    12 1 2 3 0\n255 nan 0 0 1\n0 -1.5 2.5e1 0.125 2\n";
        let cloud = decode_pcd(text.as_bytes()).unwrap();
        assert_eq!(cloud.xyz_m, [[1.0, 2.0, 3.0], [-1.5, 25.0, 0.125]]);
        assert_eq!(cloud.intensity, Some(vec![12.0, 0.0]));
        assert_eq!(cloud.skipped_non_finite, 1);
    }

    #[test]
    fn binary_pcd_with_mixed_types_and_no_intensity() {
        // x, y as F8, z as F4, a padding field of 2 bytes, organized 2 x 1
        let mut bytes = b"VERSION 0.7\nFIELDS x y z _\nSIZE 8 8 4 1\nTYPE F F F U\nCOUNT 1 1 1 2\n\
                          WIDTH 1\nHEIGHT 2\nPOINTS 2\nDATA binary\n"
            .to_vec();
        for (x, y, z) in [(1.5_f64, -2.0_f64, 3.0_f32), (0.0, 10.0, -1.0)] {
            bytes.extend_from_slice(&x.to_le_bytes());
            bytes.extend_from_slice(&y.to_le_bytes());
            bytes.extend_from_slice(&z.to_le_bytes());
            bytes.extend_from_slice(&[7, 7]);
        }
        let cloud = decode_pcd(&bytes).unwrap();
        assert_eq!(cloud.xyz_m, [[1.5, -2.0, 3.0], [0.0, 10.0, -1.0]]);
        assert_eq!(cloud.intensity, None);
    }

    #[test]
    fn header_and_data_that_disagree_are_rejected() {
        let mut bytes = encode_pcd_binary(&XYZ, &INTENSITY);
        bytes.truncate(bytes.len() - 5);
        let err = decode_pcd(&bytes).unwrap_err();
        assert_eq!(
            err,
            PcdError::DataSize {
                points: 3,
                point_bytes: 16,
                expected: 48,
                found: 43
            }
        );
        assert!(
            err.to_string().contains("header and data disagree"),
            "{err}"
        );

        let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3\n";
        assert_eq!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::AsciiRows {
                expected: 2,
                found: 1
            })
        );
        let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n";
        assert_eq!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::AsciiRowLength {
                row: 1,
                expected: 3,
                found: 2
            })
        );
        let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 q\n";
        assert_eq!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::AsciiValue {
                row: 1,
                token: "q".into()
            })
        );
        let text =
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n";
        assert_eq!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::PointsMismatch {
                points: 3,
                width: 2,
                height: 1
            })
        );
    }

    #[test]
    fn compressed_and_malformed_headers_are_rejected() {
        let text =
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n";
        let err = decode_pcd(text.as_bytes()).unwrap_err();
        assert_eq!(err, PcdError::Compressed);
        assert!(err
            .to_string()
            .contains("binary_compressed is not supported"));

        let text = "FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n";
        assert!(matches!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::MissingField { name: "z", .. })
        ));
        let text = "FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n";
        assert!(matches!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::FieldListLengths { .. })
        ));
        let text = "FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n";
        assert!(matches!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::UnsupportedField { .. })
        ));
        assert_eq!(decode_pcd(b"FIELDS x y z\n"), Err(PcdError::NoDataLine));
        let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH two\nDATA ascii\n";
        assert!(matches!(
            decode_pcd(text.as_bytes()),
            Err(PcdError::BadHeader { .. })
        ));
    }
}
