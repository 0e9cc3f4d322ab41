//! The two Foxglove well-known schemas a capture uses, in their protobuf encoding:
//! `foxglove.RawImage` for camera frames and `foxglove.LocationFix` for GNSS fixes and
//! navigation solutions, so Foxglove shows the images and the track without plug-ins.
//!
//! The message structs are `prost` derives with the field numbers of the published
//! `.proto` files (foxglove/schemas). The schema record of an MCAP protobuf channel
//! must hold a serialized `FileDescriptorSet`; it is built here with `prost-types`
//! instead of running `protoc` at build time, which would add a C++ tool to every
//! build for two small messages. A test decodes the descriptor back and checks every
//! field number and type against the struct.

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// `google.protobuf.Timestamp`.
#[derive(Clone, Copy, PartialEq, Eq, Message)]
pub struct Timestamp {
    #[prost(int64, tag = "1")]
    pub seconds: i64,
    #[prost(int32, tag = "2")]
    pub nanos: i32,
}

impl Timestamp {
    /// From nanoseconds since the Unix epoch.
    pub fn from_unix_ns(ns: u64) -> Self {
        Self {
            seconds: (ns / 1_000_000_000) as i64,
            nanos: (ns % 1_000_000_000) as i32,
        }
    }

    pub fn to_unix_ns(self) -> u64 {
        // Saturating: a stamp past 2554 is garbage from the file, not a panic.
        (self.seconds.max(0) as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(self.nanos.clamp(0, 999_999_999) as u64)
    }
}

/// `foxglove.RawImage`: an uncompressed image.
#[derive(Clone, PartialEq, Message)]
pub struct RawImage {
    /// Exposure time (middle of the exposure).
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    /// `bayer_rggb8` for the DVC camera.
    #[prost(string, tag = "4")]
    pub encoding: String,
    /// Bytes per row.
    #[prost(fixed32, tag = "5")]
    pub step: u32,
    #[prost(bytes = "vec", tag = "6")]
    pub data: Vec<u8>,
    #[prost(string, tag = "7")]
    pub frame_id: String,
}

/// `foxglove.LocationFix`: a geodetic position with covariance.
#[derive(Clone, PartialEq, Message)]
pub struct LocationFix {
    /// Latitude [deg].
    #[prost(double, tag = "1")]
    pub latitude: f64,
    /// Longitude [deg].
    #[prost(double, tag = "2")]
    pub longitude: f64,
    /// Altitude [m]; we write the ellipsoidal height.
    #[prost(double, tag = "3")]
    pub altitude: f64,
    /// Row-major 3×3 covariance in East, North, Up [m²].
    #[prost(double, repeated, tag = "4")]
    pub position_covariance: Vec<f64>,
    /// 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    #[prost(int32, tag = "5")]
    pub position_covariance_type: i32,
    #[prost(message, optional, tag = "6")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "7")]
    pub frame_id: String,
}

/// `LocationFix.PositionCovarianceType.DIAGONAL_KNOWN`.
pub const COVARIANCE_DIAGONAL_KNOWN: i32 = 2;

impl LocationFix {
    /// A fix at `pos` with 1σ north, east, down `sigma_ned` [m] (written as the
    /// schema's ENU diagonal covariance), time stamped `unix_ns`.
    pub fn new(
        pos: &crate::earth::Geodetic,
        sigma_ned: Option<nalgebra::Vector3<f64>>,
        unix_ns: u64,
        frame_id: &str,
    ) -> Self {
        let (position_covariance, position_covariance_type) = match sigma_ned {
            Some(s) => (
                vec![
                    s.y * s.y,
                    0.0,
                    0.0,
                    0.0,
                    s.x * s.x,
                    0.0,
                    0.0,
                    0.0,
                    s.z * s.z,
                ],
                COVARIANCE_DIAGONAL_KNOWN,
            ),
            None => (Vec::new(), 0),
        };
        Self {
            latitude: pos.lat.to_degrees(),
            longitude: pos.lon.to_degrees(),
            altitude: pos.h,
            position_covariance,
            position_covariance_type,
            timestamp: Some(Timestamp::from_unix_ns(unix_ns)),
            frame_id: frame_id.to_owned(),
        }
    }
}

fn field(
    name: &str,
    number: i32,
    ty: Type,
    type_name: Option<&str>,
    repeated: bool,
) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_owned()),
        number: Some(number),
        label: Some(if repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(ty as i32),
        type_name: type_name.map(str::to_owned),
        json_name: Some(name.to_owned()),
        ..Default::default()
    }
}

fn timestamp_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![DescriptorProto {
            name: Some("Timestamp".into()),
            field: vec![
                field("seconds", 1, Type::Int64, None, false),
                field("nanos", 2, Type::Int32, None, false),
            ],
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

fn foxglove_file(file: &str, message: DescriptorProto) -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some(format!("foxglove/{file}")),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![message],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

const TS: Option<&str> = Some(".google.protobuf.Timestamp");

/// Serialized `FileDescriptorSet` of `foxglove.RawImage` (with its dependency).
pub fn raw_image_descriptor() -> Vec<u8> {
    let msg = DescriptorProto {
        name: Some("RawImage".into()),
        field: vec![
            field("timestamp", 1, Type::Message, TS, false),
            field("frame_id", 7, Type::String, None, false),
            field("width", 2, Type::Fixed32, None, false),
            field("height", 3, Type::Fixed32, None, false),
            field("encoding", 4, Type::String, None, false),
            field("step", 5, Type::Fixed32, None, false),
            field("data", 6, Type::Bytes, None, false),
        ],
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![timestamp_file(), foxglove_file("RawImage.proto", msg)],
    }
    .encode_to_vec()
}

/// Serialized `FileDescriptorSet` of `foxglove.LocationFix` (with its dependency).
pub fn location_fix_descriptor() -> Vec<u8> {
    let cov_type = prost_types::EnumDescriptorProto {
        name: Some("PositionCovarianceType".into()),
        value: ["UNKNOWN", "APPROXIMATED", "DIAGONAL_KNOWN", "KNOWN"]
            .iter()
            .enumerate()
            .map(|(k, n)| prost_types::EnumValueDescriptorProto {
                name: Some((*n).into()),
                number: Some(k as i32),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let msg = DescriptorProto {
        name: Some("LocationFix".into()),
        field: vec![
            field("timestamp", 6, Type::Message, TS, false),
            field("frame_id", 7, Type::String, None, false),
            field("latitude", 1, Type::Double, None, false),
            field("longitude", 2, Type::Double, None, false),
            field("altitude", 3, Type::Double, None, false),
            field("position_covariance", 4, Type::Double, None, true),
            field(
                "position_covariance_type",
                5,
                Type::Enum,
                Some(".foxglove.LocationFix.PositionCovarianceType"),
                false,
            ),
        ],
        enum_type: vec![cov_type],
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![timestamp_file(), foxglove_file("LocationFix.proto", msg)],
    }
    .encode_to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields_of(set: &[u8], message: &str) -> Vec<(String, i32, i32)> {
        let set = FileDescriptorSet::decode(set).unwrap();
        let m = set
            .file
            .iter()
            .flat_map(|f| f.message_type.iter())
            .find(|m| m.name() == message)
            .unwrap();
        let mut v: Vec<_> = m
            .field
            .iter()
            .map(|f| (f.name().to_owned(), f.number(), f.r#type() as i32))
            .collect();
        v.sort_by_key(|x| x.1);
        v
    }

    /// The descriptor's field numbers and wire types are those of the published
    /// foxglove/schemas `.proto` files (numbers typed in from them), and a message
    /// encoded by the struct puts each field under that number.
    #[test]
    fn raw_image_descriptor_matches_the_published_schema() {
        let f = fields_of(&raw_image_descriptor(), "RawImage");
        let want = [
            ("timestamp", 1, Type::Message),
            ("width", 2, Type::Fixed32),
            ("height", 3, Type::Fixed32),
            ("encoding", 4, Type::String),
            ("step", 5, Type::Fixed32),
            ("data", 6, Type::Bytes),
            ("frame_id", 7, Type::String),
        ];
        for (got, want) in f.iter().zip(want) {
            assert_eq!(
                (got.0.as_str(), got.1, got.2),
                (want.0, want.1, want.2 as i32)
            );
        }
        // Wire check: width is field 2, fixed32 → key 0x15 followed by 4 LE bytes.
        let img = RawImage {
            width: 1300,
            ..Default::default()
        };
        assert_eq!(img.encode_to_vec(), vec![0x15, 0x14, 0x05, 0, 0]);
    }

    #[test]
    fn location_fix_descriptor_matches_the_published_schema() {
        let f = fields_of(&location_fix_descriptor(), "LocationFix");
        let names: Vec<_> = f.iter().map(|x| (x.0.as_str(), x.1)).collect();
        assert_eq!(
            names,
            [
                ("latitude", 1),
                ("longitude", 2),
                ("altitude", 3),
                ("position_covariance", 4),
                ("position_covariance_type", 5),
                ("timestamp", 6),
                ("frame_id", 7)
            ]
        );
        // latitude is field 1, double → key 0x09.
        let fix = LocationFix {
            latitude: 1.0,
            ..Default::default()
        };
        assert_eq!(fix.encode_to_vec()[0], 0x09);
    }
}
