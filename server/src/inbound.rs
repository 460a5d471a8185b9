//! Requests as they arrive: the stream's codec reads each message's bytes and checks them
//! **before** they are decoded, so that what a request declares never decides what the
//! server allocates, and a malformed request costs its stream one error answer, not the
//! stream.
//!
//! - Size: a message over `--max-message-bytes` is refused unread (the transport itself
//!   ends a stream only beyond [`ServerConfig::transport_limit_bytes`]).
//! - Structure ([`scan`]): the protocol's messages are walked on the wire with prost's own
//!   wire-format primitives, counting what decoding would allocate: every value of every
//!   tensor, map entry, string, shape dimension and requested UID, against what any field of
//!   that request may hold ([`Limits`]); and every string (world names, setting names, string
//!   tensors, type URLs) is checked to be UTF-8, naming the field. Decoding then allocates at
//!   most the message's bytes plus about 150 bytes per counted element.
//! - Then prost decodes the message; a decoding error (a malformed message) is an
//!   `INVALID_ARGUMENT` answer naming it.
//!
//! Why a walk of our own: prost (the decoder tonic uses) has no limit on repeated fields or
//! map entries, and a map entry or an empty string costs 2 bytes on the wire and 24 to 100
//! bytes decoded; a 16 MiB request could take a gigabyte. tonic's own codec ends the stream
//! on any decoding error, invalid UTF-8 included. The walk uses `prost::encoding`'s key and
//! varint readers and knows only the field numbers of `dm_env_rpc.v1`'s requests.

use bytes::Bytes;
use prost::encoding::{decode_key, decode_varint, WireType};
use prost::Message;
use tonic::codec::{DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::Status;

use crate::config::ServerConfig;
use crate::error::RequestError;
use crate::proto::dm_env_rpc::v1::EnvironmentRequest;

/// Most entries of one request's maps (settings, actions): every request of the protocol
/// has a handful of legitimate names.
pub const MAX_MAP_ENTRIES: usize = 64;
/// Most UIDs one Step may request (a world has about 100 observations).
pub const MAX_REQUESTED_OBSERVATIONS: usize = 4096;
/// Most dimensions of a tensor's shape (NumPy's own limit is 32 in NumPy 1, 64 in NumPy 2).
pub const MAX_DIMS: usize = 64;
/// Longest world name, setting name or type URL, bytes (world names are 38 bytes).
pub const MAX_NAME_BYTES: usize = 1024;

/// What one request may hold, from the server's settings.
#[derive(Clone, Debug)]
pub struct Limits {
    /// `--max-message-bytes`.
    pub max_message_bytes: usize,
    /// Most values of one tensor: the largest field is an action of `[--max-envs, 2]`.
    pub max_tensor_elements: usize,
    /// Most elements (values, entries, strings, dimensions, UIDs) over a whole request:
    /// 4 × `--max-envs` + 4096 (a Reset's `seeds`, `seeds_present` and `reset_mask` hold
    /// 3 × N).
    pub max_request_elements: usize,
}

impl Limits {
    /// The limits of a server with settings `cfg`.
    pub fn new(cfg: &ServerConfig) -> Self {
        let n = cfg.max_envs;
        Limits {
            max_message_bytes: cfg.max_message_bytes,
            max_tensor_elements: n.saturating_mul(finstab_core::ACT_DIM),
            max_request_elements: n.saturating_mul(4).saturating_add(4096),
        }
    }
}

/// One message of a stream as the codec read it.
#[derive(Debug)]
pub enum Inbound {
    /// A request that passed the checks and decoded.
    Request(EnvironmentRequest),
    /// A request refused before or while decoding: the stream answers it with this error
    /// and reads on.
    Refused(RequestError),
}

/// Checks and decodes one message (see the module docs).
pub fn decode(bytes: Bytes, limits: &Limits) -> Inbound {
    if bytes.len() > limits.max_message_bytes {
        return Inbound::Refused(RequestError::limit(
            &format!("request: {} bytes", bytes.len()),
            "--max-message-bytes",
            limits.max_message_bytes,
        ));
    }
    if let Err(e) = scan(&bytes, limits) {
        return Inbound::Refused(e);
    }
    match EnvironmentRequest::decode(bytes) {
        Ok(r) => Inbound::Request(r),
        Err(e) => Inbound::Refused(RequestError::invalid(format!(
            "request: not a valid dm_env_rpc message ({e})"
        ))),
    }
}

/// One field as it sits on the wire.
enum Field<'a> {
    Varint,
    Fixed,
    Bytes(&'a [u8]),
}

/// Calls `f(number, field)` for every field of the message `buf`; `what` names the message
/// in errors.
fn fields<'a>(
    mut buf: &'a [u8],
    what: &dyn Fn() -> String,
    mut f: impl FnMut(u32, Field<'a>) -> Result<(), RequestError>,
) -> Result<(), RequestError> {
    let malformed = |detail: String| {
        RequestError::invalid(format!(
            "{}: not a valid protobuf message ({detail})",
            what()
        ))
    };
    while !buf.is_empty() {
        let (tag, wire) = decode_key(&mut buf).map_err(|e| malformed(e.to_string()))?;
        let field = match wire {
            WireType::Varint => {
                decode_varint(&mut buf).map_err(|e| malformed(e.to_string()))?;
                Field::Varint
            }
            WireType::SixtyFourBit | WireType::ThirtyTwoBit => {
                let k = if wire == WireType::SixtyFourBit { 8 } else { 4 };
                if buf.len() < k {
                    return Err(malformed("truncated".into()));
                }
                buf = &buf[k..];
                Field::Fixed
            }
            WireType::LengthDelimited => {
                let len = decode_varint(&mut buf).map_err(|e| malformed(e.to_string()))?;
                let len = usize::try_from(len)
                    .ok()
                    .filter(|&l| l <= buf.len())
                    .ok_or_else(|| malformed("a length beyond the message".into()))?;
                let (data, rest) = buf.split_at(len);
                buf = rest;
                Field::Bytes(data)
            }
            WireType::StartGroup | WireType::EndGroup => {
                return Err(malformed(
                    "groups (wire types 3 and 4) are not used by dm_env_rpc".into(),
                ))
            }
        };
        f(tag, field)?;
    }
    Ok(())
}

/// The counts of one request against its [`Limits`].
struct Scan<'l> {
    limits: &'l Limits,
    elements: usize,
    entries: usize,
    /// Requested UIDs over the whole request (prost merges repeated `step` fields).
    requested: usize,
}

fn sub<'a>(field: Field<'a>, what: &dyn Fn() -> String) -> Result<&'a [u8], RequestError> {
    match field {
        Field::Bytes(b) => Ok(b),
        _ => Err(RequestError::invalid(format!(
            "{}: not a valid protobuf message (wrong wire type)",
            what()
        ))),
    }
}

/// Checks `buf`, the bytes of an `EnvironmentRequest` (see the module docs).
pub fn scan(buf: &[u8], limits: &Limits) -> Result<(), RequestError> {
    let mut s = Scan {
        limits,
        elements: 0,
        entries: 0,
        requested: 0,
    };
    fields(buf, &|| "request".into(), |tag, f| {
        let name = match tag {
            1 => "create_world",
            2 => "join_world",
            3 => "step",
            4 => "reset",
            5 => "reset_world",
            6 => "leave_world",
            7 => "destroy_world",
            15 => "extension",
            _ => return Ok(()), // unknown fields are skipped by the decoder
        };
        let what = || name.to_string();
        let m = sub(f, &what)?;
        match tag {
            // CreateWorld { settings = 1 }, Reset { settings = 1 }
            1 | 4 => fields(m, &what, |t, f| match t {
                1 => s.setting(sub(f, &what)?, name),
                _ => Ok(()),
            }),
            // JoinWorld, ResetWorld { world_name = 1, settings = 2 }
            2 | 5 => fields(m, &what, |t, f| match t {
                1 => name_string(sub(f, &what)?, &|| format!("{name}.world_name")),
                2 => s.setting(sub(f, &what)?, name),
                _ => Ok(()),
            }),
            // Step { actions = 1 (map<uint64, Tensor>), requested_observations = 2 }
            3 => fields(m, &what, |t, f| match t {
                1 => s.action(sub(f, &what)?),
                2 => {
                    let n = varints(f, &|| "step.requested_observations".into())?;
                    s.requested += n;
                    if s.requested > MAX_REQUESTED_OBSERVATIONS {
                        return Err(RequestError::invalid(format!(
                            "requested_observations: more than \
                                     {MAX_REQUESTED_OBSERVATIONS} UIDs (a world has about 100 \
                                     observations)"
                        )));
                    }
                    s.count(n, &|| "step.requested_observations".into())
                }
                _ => Ok(()),
            }),
            // DestroyWorld { world_name = 1 }
            7 => fields(m, &what, |t, f| match t {
                1 => name_string(sub(f, &what)?, &|| "destroy_world.world_name".into()),
                _ => Ok(()),
            }),
            15 => any(m, &|| "extension".into()),
            _ => Ok(()), // LeaveWorld has no fields
        }
    })
}

/// Checks a string field: UTF-8, at most [`MAX_NAME_BYTES`].
fn name_string(b: &[u8], what: &dyn Fn() -> String) -> Result<(), RequestError> {
    if b.len() > MAX_NAME_BYTES {
        return Err(RequestError::invalid(format!(
            "{}: {} bytes (at most {MAX_NAME_BYTES})",
            what(),
            b.len()
        )));
    }
    utf8(b, what)
}

fn utf8(b: &[u8], what: &dyn Fn() -> String) -> Result<(), RequestError> {
    std::str::from_utf8(b).map(|_| ()).map_err(|e| {
        RequestError::invalid(format!(
            "{}: not valid UTF-8 (at byte {})",
            what(),
            e.valid_up_to()
        ))
    })
}

/// `google.protobuf.Any { type_url = 1, value = 2 }`: the URL must be UTF-8.
fn any(b: &[u8], what: &dyn Fn() -> String) -> Result<(), RequestError> {
    fields(b, what, |t, f| match t {
        1 => name_string(sub(f, what)?, &|| format!("{}.type_url", what())),
        _ => Ok(()),
    })
}

/// Number of values of a repeated varint field (packed or one unpacked value).
fn varints(f: Field<'_>, what: &dyn Fn() -> String) -> Result<usize, RequestError> {
    match f {
        Field::Varint => Ok(1),
        Field::Bytes(b) => {
            // A packed varint ends at each byte without the continuation bit.
            if b.last().is_some_and(|&x| x & 0x80 != 0) {
                return Err(RequestError::invalid(format!(
                    "{}: not a valid protobuf message (a truncated varint)",
                    what()
                )));
            }
            Ok(b.iter().filter(|&&x| x & 0x80 == 0).count())
        }
        Field::Fixed => Err(RequestError::invalid(format!(
            "{}: not a valid protobuf message (wrong wire type)",
            what()
        ))),
    }
}

/// Number of values of a repeated fixed-size field of `size` bytes (packed or unpacked).
fn fixed(f: Field<'_>, size: usize, what: &dyn Fn() -> String) -> Result<usize, RequestError> {
    match f {
        Field::Fixed => Ok(1),
        Field::Bytes(b) if b.len() % size == 0 => Ok(b.len() / size),
        _ => Err(RequestError::invalid(format!(
            "{}: not a valid protobuf message (a packed array of {size}-byte values with a \
             length that is not a multiple of {size})",
            what()
        ))),
    }
}

impl Scan<'_> {
    /// Counts `n` elements against the request's total.
    fn count(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<(), RequestError> {
        self.elements = self.elements.saturating_add(n);
        if self.elements > self.limits.max_request_elements {
            return Err(RequestError::invalid(format!(
                "{}: the request holds more than {} elements (values, entries, strings): more \
                 than its fields may hold with --max-envs",
                what(),
                self.limits.max_request_elements
            )));
        }
        Ok(())
    }

    /// Counts one map entry.
    fn entry(&mut self, what: &dyn Fn() -> String) -> Result<(), RequestError> {
        self.entries += 1;
        if self.entries > MAX_MAP_ENTRIES {
            return Err(RequestError::invalid(format!(
                "{}: more than {MAX_MAP_ENTRIES} entries",
                what()
            )));
        }
        self.count(1, what)
    }

    /// A `map<string, Tensor>` entry of `settings` { key = 1, value = 2 }. Every key is
    /// checked and every value occurrence counted into one tensor: prost merges the
    /// occurrences of an entry's value (their arrays appended), keeping the last key.
    fn setting(&mut self, b: &[u8], request: &str) -> Result<(), RequestError> {
        let what = || format!("{request}.settings");
        self.entry(&what)?;
        let mut key: Option<&[u8]> = None;
        let mut values: Vec<&[u8]> = Vec::new();
        fields(b, &what, |t, f| {
            match t {
                1 => {
                    let k = sub(f, &what)?;
                    name_string(k, &|| format!("{request}.settings: a setting name"))?;
                    key = Some(k);
                }
                2 => values.push(sub(f, &what)?),
                _ => {}
            }
            Ok(())
        })?;
        self.count(values.len(), &what)?;
        let shown = String::from_utf8_lossy(key.unwrap_or_default()).into_owned();
        let mut t = TensorCount::default();
        for v in values {
            self.tensor(v, &mut t, &|| shown.clone())?;
        }
        Ok(())
    }

    /// A `map<uint64, Tensor>` entry of `actions` { key = 1, value = 2 } (its value
    /// occurrences counted into one tensor, as prost merges them).
    fn action(&mut self, b: &[u8]) -> Result<(), RequestError> {
        let what = || "actions".to_string();
        self.entry(&what)?;
        let mut t = TensorCount::default();
        fields(b, &what, |tag, f| match tag {
            2 => self.tensor(sub(f, &what)?, &mut t, &what),
            _ => Ok(()),
        })
    }

    /// A `Tensor` (one occurrence of a message that prost merges into `t`): its payload's
    /// values (every dtype, the arrays of repeated occurrences appended) and its shape's
    /// dimensions, each an element of the request.
    fn tensor(
        &mut self,
        b: &[u8],
        t: &mut TensorCount,
        what: &dyn Fn() -> String,
    ) -> Result<(), RequestError> {
        let max = self.limits.max_tensor_elements;
        let too_many = |n: usize| {
            RequestError::invalid(format!(
                "{}: more than {max} values ({n} or more): more than any field holds (an \
                 action of --max-envs envs)",
                what()
            ))
        };
        fields(b, what, |tag, f| {
            let n = match tag {
                // FloatArray, DoubleArray { repeated float/double array = 1 }
                1 | 2 => {
                    let size = if tag == 1 { 4 } else { 8 };
                    let mut n = 0;
                    fields(sub(f, what)?, what, |u, g| {
                        if u == 1 {
                            n += fixed(g, size, what)?;
                        }
                        Ok(())
                    })?;
                    n
                }
                // Int8Array, Uint8Array { bytes array = 1 }
                3 | 6 => {
                    let mut n = 0;
                    fields(sub(f, what)?, what, |u, g| {
                        if u == 1 {
                            n += sub(g, what)?.len();
                        }
                        Ok(())
                    })?;
                    n
                }
                // Int32, Int64, Uint32, Uint64, Bool arrays { repeated varint array = 1 }
                4 | 5 | 7 | 8 | 9 => {
                    let mut n = 0;
                    fields(sub(f, what)?, what, |u, g| {
                        if u == 1 {
                            n += varints(g, what)?;
                        }
                        Ok(())
                    })?;
                    n
                }
                // StringArray { repeated string array = 1 }
                10 => {
                    let mut n = 0usize;
                    fields(sub(f, what)?, what, |u, g| {
                        if u == 1 {
                            let k = n;
                            utf8(sub(g, what)?, &|| format!("{}: string {k}", what()))?;
                            n += 1;
                        }
                        Ok(())
                    })?;
                    n
                }
                // ProtoArray { repeated Any array = 1 }
                11 => {
                    let mut n = 0;
                    fields(sub(f, what)?, what, |u, g| {
                        if u == 1 {
                            any(sub(g, what)?, what)?;
                            n += 1;
                        }
                        Ok(())
                    })?;
                    n
                }
                // repeated int32 shape = 15
                15 => {
                    let n = varints(f, what)?;
                    t.dims = t.dims.saturating_add(n);
                    if t.dims > MAX_DIMS {
                        return Err(RequestError::invalid(format!(
                            "{}: a shape of more than {MAX_DIMS} dimensions",
                            what()
                        )));
                    }
                    return self.count(n.max(1), what);
                }
                _ => return Ok(()),
            };
            t.values = t.values.saturating_add(n);
            if t.values > max {
                return Err(too_many(t.values));
            }
            self.count(n.max(1), what)
        })
    }
}

/// The values and shape dimensions of one tensor, over the occurrences prost merges.
#[derive(Default)]
struct TensorCount {
    values: usize,
    dims: usize,
}

/// The stream's codec: answers are written as encoded; requests are read as [`Inbound`].
#[derive(Clone, Debug)]
pub struct Codec {
    limits: std::sync::Arc<Limits>,
}

impl Codec {
    /// A codec checking requests against `limits`.
    pub fn new(limits: std::sync::Arc<Limits>) -> Self {
        Codec { limits }
    }
}

/// Writes answers, encoded already (an `EnvironmentResponse`'s bytes: large ones are
/// encoded on a blocking thread, never on the serving threads).
#[derive(Debug, Default)]
pub struct AnswerEncoder;

impl Encoder for AnswerEncoder {
    type Item = Bytes;
    type Error = Status;
    fn encode(&mut self, item: Bytes, dst: &mut EncodeBuf<'_>) -> Result<(), Self::Error> {
        bytes::BufMut::put_slice(dst, &item);
        Ok(())
    }
}

/// Reads requests (see the module docs).
#[derive(Debug)]
pub struct RequestDecoder {
    limits: std::sync::Arc<Limits>,
}

impl Decoder for RequestDecoder {
    type Item = Inbound;
    type Error = Status;
    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<Inbound>, Status> {
        // The whole message is buffered already (tonic hands over one message's bytes):
        // taking them consumes the message however it decodes, so the stream stays in step.
        let bytes = bytes::Buf::copy_to_bytes(buf, bytes::Buf::remaining(buf));
        Ok(Some(decode(bytes, &self.limits)))
    }
}

impl tonic::codec::Codec for Codec {
    type Encode = Bytes;
    type Decode = Inbound;
    type Encoder = AnswerEncoder;
    type Decoder = RequestDecoder;
    fn encoder(&mut self) -> Self::Encoder {
        AnswerEncoder
    }
    fn decoder(&mut self) -> Self::Decoder {
        RequestDecoder {
            limits: std::sync::Arc::clone(&self.limits),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proto::dm_env_rpc::v1::environment_request::Payload as Req;
    use crate::proto::dm_env_rpc::v1::*;
    use crate::tensor;
    use std::collections::HashMap;

    fn limits() -> Limits {
        Limits::new(&ServerConfig::default())
    }

    fn bytes_of(p: Req) -> Bytes {
        EnvironmentRequest { payload: Some(p) }
            .encode_to_vec()
            .into()
    }

    fn refused(b: Bytes) -> String {
        match decode(b, &limits()) {
            Inbound::Refused(e) => e.message,
            Inbound::Request(r) => panic!("accepted: {r:?}"),
        }
    }

    #[test]
    fn good_requests_pass_unchanged() {
        let mut settings = HashMap::new();
        settings.insert(
            "config".into(),
            tensor::strings(vec!["realistic".into()], &[]),
        );
        settings.insert("num_envs".into(), tensor::int64s(vec![4], &[]));
        let mut actions = HashMap::new();
        actions.insert(2, tensor::doubles(vec![0.5; 8], &[4, 2]));
        for p in [
            Req::CreateWorld(CreateWorldRequest { settings }),
            Req::Step(StepRequest {
                actions,
                requested_observations: vec![1, 2, 3, 300, 1 << 40],
            }),
            Req::JoinWorld(JoinWorldRequest {
                world_name: "world-x".into(),
                settings: HashMap::new(),
            }),
            Req::LeaveWorld(LeaveWorldRequest {}),
        ] {
            let b = bytes_of(p.clone());
            match decode(b, &limits()) {
                Inbound::Request(r) => assert_eq!(r.payload, Some(p)),
                Inbound::Refused(e) => panic!("{e}"),
            }
        }
    }

    /// A packed uint64 array of `n` one-byte varints inside `Tensor.uint64s` (field 8),
    /// hand-encoded so that the test does not allocate what it declares.
    fn raw_tensor_u64s(n: usize) -> Vec<u8> {
        let mut inner = vec![0x0a]; // Uint64Array.array, length-delimited
        prost::encoding::encode_varint(n as u64, &mut inner);
        inner.extend(std::iter::repeat_n(1u8, n));
        let mut t = vec![0x42]; // Tensor.uint64s = 8, length-delimited
        prost::encoding::encode_varint(inner.len() as u64, &mut t);
        t.extend(inner);
        t
    }

    fn wrap(tag: u8, body: &[u8]) -> Vec<u8> {
        let mut v = vec![tag];
        prost::encoding::encode_varint(body.len() as u64, &mut v);
        v.extend_from_slice(body);
        v
    }

    #[test]
    fn what_decoding_would_allocate_is_counted_first() {
        // A settings entry whose tensor holds more values than any field.
        let t = raw_tensor_u64s(200_000);
        let entry = [wrap(0x0a, b"seeds"), wrap(0x12, &t)].concat();
        let create = wrap(0x0a, &entry); // CreateWorldRequest.settings = 1
        let req = wrap(0x0a, &create); // EnvironmentRequest.create_world = 1
        let m = refused(req.into());
        assert!(m.starts_with("seeds: more than 131072 values"), "{m}");
        // 100 000 empty map entries (2 bytes each on the wire, ~100 bytes decoded).
        let mut create = Vec::new();
        for _ in 0..100_000 {
            create.extend([0x0a, 0x00]);
        }
        let m = refused(wrap(0x0a, &create).into());
        assert!(m.contains("more than 64 entries"), "{m}");
        // A million requested UIDs.
        let mut step = vec![0x12];
        prost::encoding::encode_varint(1_000_000, &mut step);
        step.extend(std::iter::repeat_n(1u8, 1_000_000));
        let m = refused(wrap(0x1a, &step).into());
        assert!(
            m.starts_with("requested_observations: more than 4096"),
            "{m}"
        );
        // A shape of 10 000 dimensions.
        let mut shape = vec![0x7a]; // Tensor.shape = 15, packed
        prost::encoding::encode_varint(10_000, &mut shape);
        shape.extend(std::iter::repeat_n(1u8, 10_000));
        let entry = [wrap(0x0a, b"num_envs"), wrap(0x12, &shape)].concat();
        let m = refused(wrap(0x0a, &wrap(0x0a, &entry)).into());
        assert!(m.contains("more than 64 dimensions"), "{m}");
    }

    /// prost merges the repeated occurrences of a map entry's value (and of a request's
    /// payload): the scan counts them together.
    #[test]
    fn merged_occurrences_are_counted_together() {
        let small = raw_tensor_u64s(2);
        let entry = [wrap(0x0a, b"seeds"), wrap(0x12, &small), wrap(0x12, &small)].concat();
        let req = wrap(0x22, &wrap(0x0a, &entry)); // Reset { settings }
        match decode(req.into(), &limits()) {
            Inbound::Request(EnvironmentRequest {
                payload: Some(Req::Reset(r)),
            }) => match &r.settings["seeds"].payload {
                Some(crate::proto::dm_env_rpc::v1::tensor::Payload::Uint64s(a)) => {
                    assert_eq!(a.array, vec![1; 4], "prost appends the occurrences")
                }
                other => panic!("{other:?}"),
            },
            other => panic!("{other:?}"),
        }
        // A value of 100 000 elements twice over, then an empty one: refused.
        let half = raw_tensor_u64s(100_000);
        let entry = [
            wrap(0x0a, b"seeds"),
            wrap(0x12, &half),
            wrap(0x12, &half),
            wrap(0x12, b""),
        ]
        .concat();
        let m = refused(wrap(0x22, &wrap(0x0a, &entry)).into());
        assert!(m.starts_with("seeds: more than 131072 values"), "{m}");
        // Shapes of 40 dimensions in two occurrences of an action's value.
        let mut shape = vec![0x7a];
        prost::encoding::encode_varint(40, &mut shape);
        shape.extend(std::iter::repeat_n(1u8, 40));
        let entry = [vec![0x08, 0x02], wrap(0x12, &shape), wrap(0x12, &shape)].concat();
        let m = refused(wrap(0x1a, &wrap(0x0a, &entry)).into());
        assert!(m.contains("more than 64 dimensions"), "{m}");
        // Requested UIDs over two occurrences of the step.
        let mut uids = vec![0x12];
        prost::encoding::encode_varint(3000, &mut uids);
        uids.extend(std::iter::repeat_n(1u8, 3000));
        let step = wrap(0x1a, &uids);
        let m = refused([step.clone(), step].concat().into());
        assert!(
            m.starts_with("requested_observations: more than 4096"),
            "{m}"
        );
    }

    #[test]
    fn invalid_utf8_is_named_not_fatal() {
        let join = [wrap(0x0a, b"world-\xff")].concat();
        let m = refused(wrap(0x12, &join).into());
        assert_eq!(m, "join_world.world_name: not valid UTF-8 (at byte 6)");
        let strings = wrap(0x0a, b"\xc3\x28"); // StringArray.array
        let tensor = wrap(0x52, &strings); // Tensor.strings = 10
        let entry = [wrap(0x0a, b"config"), wrap(0x12, &tensor)].concat();
        let m = refused(wrap(0x0a, &wrap(0x0a, &entry)).into());
        assert_eq!(m, "config: string 0: not valid UTF-8 (at byte 0)");
        let entry = [wrap(0x0a, b"\xfe"), wrap(0x12, &tensor)].concat();
        let m = refused(wrap(0x22, &wrap(0x0a, &entry)).into());
        assert!(
            m.starts_with("reset.settings: a setting name: not valid UTF-8"),
            "{m}"
        );
    }

    #[test]
    fn malformed_bytes_are_refused_by_name() {
        for b in [
            &b"\xff\xff\xff"[..],
            &b"\x0a\x05ab"[..],
            &b"\x1a\x02\x12\x81"[..],
            &b"\x0b"[..],
        ] {
            let m = refused(Bytes::copy_from_slice(b));
            assert!(m.contains("not a valid"), "{m}");
        }
        let big = vec![0u8; limits().max_message_bytes + 1];
        let m = refused(big.into());
        assert!(m.contains("--max-message-bytes"), "{m}");
    }
}
