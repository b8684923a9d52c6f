//! The RustDDS adapters that pass a sample's serialised bytes through untouched.
//!
//! RustDDS splits the 4-byte encapsulation header off a received payload and hands the
//! adapter the representation identifier and the bytes after it; the two option bytes
//! are not handed over (RTPS 2.3 §10.5: receivers ignore them), so a received message's
//! header is rebuilt as `identifier, 00 00`. On sending, RustDDS writes the header from
//! [`RawAdapter::output_encoding`] (little-endian CDR, options 00 00).

use ros2_client::dds::rustdds::{
    RepresentationIdentifier,
    bytes::Bytes,
    no_key::{Decode, DefaultDecoder, DeserializerAdapter, SerializerAdapter},
};
use std::convert::Infallible;

/// One serialised message: the 4-byte encapsulation header, then the CDR body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCdr(pub Vec<u8>);

/// Passes samples through as [`RawCdr`] in both directions.
#[derive(Debug, Clone, Copy)]
pub struct RawAdapter;

/// The decoder behind [`RawAdapter`]: prepends the header, copies the body.
#[derive(Debug, Clone, Copy)]
pub struct RawDecoder;

/// Plain CDR in either byte order: what ROS 2 middlewares send, and what
/// `subtrack_perception::ros::cdr` decodes. Other representations are dropped by RustDDS.
const ENCODINGS: [RepresentationIdentifier; 2] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
];

impl DeserializerAdapter<RawCdr> for RawAdapter {
    type Error = Infallible;
    type Decoded = RawCdr;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: RawCdr) -> RawCdr {
        decoded
    }
}

impl DefaultDecoder<RawCdr> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

impl<'de> Decode<'de, RawCdr> for RawDecoder {
    type Error = Infallible;

    fn decode_bytes(
        self,
        input_bytes: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawCdr, Infallible> {
        let mut v = Vec::with_capacity(4 + input_bytes.len());
        v.extend_from_slice(&encoding.to_bytes());
        v.extend_from_slice(&[0, 0]);
        v.extend_from_slice(input_bytes);
        Ok(RawCdr(v))
    }
}

impl SerializerAdapter<RawCdr> for RawAdapter {
    type Error = Infallible;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    /// The body after the header; the publisher has checked the header already.
    fn to_bytes(value: &RawCdr) -> Result<Bytes, Infallible> {
        Ok(Bytes::copy_from_slice(value.0.get(4..).unwrap_or_default()))
    }
}
