//! Just enough of the protobuf wire format to read an ONNX model's tensor names and to add an
//! intermediate tensor as a graph output, without a protobuf code generator.
//!
//! Adding an output works on the serialized bytes: a `ModelProto` is copied field by field
//! unchanged (every field, known or not, keeps its exact bytes) except its `graph` (field 7),
//! whose bytes are re-emitted with one `output` entry (`GraphProto` field 12, a
//! `ValueInfoProto` holding only the name) appended per new output, and its length prefix
//! rewritten. Protobuf repeated fields concatenate, so an entry appended after the graph's
//! other fields is simply one more graph output; ONNX Runtime infers its type. Decoding into
//! generated messages and re-encoding would instead drop fields the message set does not know.

/// `ModelProto.graph`.
const MODEL_GRAPH: u32 = 7;
/// `GraphProto.node`.
const GRAPH_NODE: u32 = 1;
/// `GraphProto.input`.
const GRAPH_INPUT: u32 = 11;
/// `GraphProto.output`.
const GRAPH_OUTPUT: u32 = 12;
/// `GraphProto.value_info`.
const GRAPH_VALUE_INFO: u32 = 13;
/// `NodeProto.output`.
const NODE_OUTPUT: u32 = 2;
/// `ValueInfoProto.name`.
const VALUE_INFO_NAME: u32 = 1;

/// Wire type of length-delimited fields.
const LEN: u8 = 2;

/// One field of a message: its number, wire type, payload (for length-delimited fields) and
/// the whole field's bytes (key included).
struct Field<'a> {
    number: u32,
    wire: u8,
    payload: &'a [u8],
    raw: &'a [u8],
}

fn varint(buf: &[u8], pos: &mut usize) -> Result<u64, String> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let b = *buf.get(*pos).ok_or("truncated varint")?;
        *pos += 1;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err("varint longer than 10 bytes".into())
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Splits a message into its fields.
fn fields(buf: &[u8]) -> Result<Vec<Field<'_>>, String> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let start = pos;
        let key = varint(buf, &mut pos)?;
        let number = u32::try_from(key >> 3).map_err(|_| "field number out of range")?;
        if number == 0 {
            return Err("field number 0".into());
        }
        let wire = (key & 7) as u8;
        let mut payload: &[u8] = &[];
        match wire {
            0 => {
                varint(buf, &mut pos)?;
            }
            1 => pos += 8,
            5 => pos += 4,
            LEN => {
                let len = usize::try_from(varint(buf, &mut pos)?).map_err(|_| "length too big")?;
                let end = pos.checked_add(len).ok_or("length too big")?;
                payload = buf.get(pos..end).ok_or("truncated field")?;
                pos = end;
            }
            w => return Err(format!("unsupported wire type {w}")),
        }
        if pos > buf.len() {
            return Err("truncated field".into());
        }
        out.push(Field {
            number,
            wire,
            payload,
            raw: &buf[start..pos],
        });
    }
    Ok(out)
}

fn string(bytes: &[u8]) -> Result<String, String> {
    String::from_utf8(bytes.to_vec()).map_err(|_| "a name is not utf-8".to_string())
}

/// The names in an ONNX model's main graph.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct GraphNames {
    /// Graph inputs (weights included for old models that list them).
    pub inputs: Vec<String>,
    /// Graph outputs.
    pub outputs: Vec<String>,
    /// Every tensor a node produces, in node order.
    pub node_outputs: Vec<String>,
    /// Names with value info (shape annotations).
    pub value_info: Vec<String>,
}

impl GraphNames {
    /// Whether `name` is a tensor of the graph that can be fetched: a node output or a graph
    /// input or output.
    pub fn has_tensor(&self, name: &str) -> bool {
        self.outputs.iter().any(|n| n == name)
            || self.node_outputs.iter().any(|n| n == name)
            || self.inputs.iter().any(|n| n == name)
    }

    /// Every fetchable name once, in graph order.
    pub fn tensors(&self) -> Vec<&str> {
        let mut seen = std::collections::HashSet::new();
        self.inputs
            .iter()
            .chain(&self.node_outputs)
            .chain(&self.outputs)
            .map(String::as_str)
            .filter(|n| !n.is_empty() && seen.insert(*n))
            .collect()
    }
}

/// Reads the graph's tensor names from a serialized `ModelProto`.
pub fn graph_names(model: &[u8]) -> Result<GraphNames, String> {
    let mut names = GraphNames::default();
    let mut has_graph = false;
    for f in fields(model)? {
        if f.number != MODEL_GRAPH || f.wire != LEN {
            continue;
        }
        has_graph = true;
        for g in fields(f.payload)? {
            if g.wire != LEN {
                continue;
            }
            match g.number {
                GRAPH_NODE => {
                    for n in fields(g.payload)? {
                        if n.number == NODE_OUTPUT && n.wire == LEN {
                            names.node_outputs.push(string(n.payload)?);
                        }
                    }
                }
                GRAPH_INPUT | GRAPH_OUTPUT | GRAPH_VALUE_INFO => {
                    let name = fields(g.payload)?
                        .into_iter()
                        .find(|v| v.number == VALUE_INFO_NAME && v.wire == LEN)
                        .map(|v| string(v.payload))
                        .transpose()?
                        .unwrap_or_default();
                    match g.number {
                        GRAPH_INPUT => names.inputs.push(name),
                        GRAPH_OUTPUT => names.outputs.push(name),
                        _ => names.value_info.push(name),
                    }
                }
                _ => {}
            }
        }
    }
    if !has_graph {
        return Err("the model has no graph".into());
    }
    Ok(names)
}

/// Returns `model` with each of `names` appended as a graph output (see the module docs).
pub fn add_graph_outputs(model: &[u8], names: &[&str]) -> Result<Vec<u8>, String> {
    let mut extra = Vec::new();
    for name in names {
        let mut vi = Vec::new();
        put_varint(&mut vi, u64::from(VALUE_INFO_NAME << 3 | u32::from(LEN)));
        put_varint(&mut vi, name.len() as u64);
        vi.extend_from_slice(name.as_bytes());
        put_varint(&mut extra, u64::from(GRAPH_OUTPUT << 3 | u32::from(LEN)));
        put_varint(&mut extra, vi.len() as u64);
        extra.extend_from_slice(&vi);
    }
    let top = fields(model)?;
    let Some(last_graph) = top
        .iter()
        .rposition(|f| f.number == MODEL_GRAPH && f.wire == LEN)
    else {
        return Err("the model has no graph".into());
    };
    let mut out = Vec::with_capacity(model.len() + extra.len() + 8);
    for (i, f) in top.iter().enumerate() {
        if i == last_graph {
            put_varint(&mut out, u64::from(MODEL_GRAPH << 3 | u32::from(LEN)));
            put_varint(&mut out, (f.payload.len() + extra.len()) as u64);
            out.extend_from_slice(f.payload);
            out.extend_from_slice(&extra);
        } else {
            out.extend_from_slice(f.raw);
        }
    }
    Ok(out)
}

/// Levenshtein distance in characters.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// The `k` candidates closest to `name` by edit distance; ties go to the longer common
/// prefix, then the closer length, then graph order.
pub fn nearest<'a>(
    name: &str,
    candidates: impl IntoIterator<Item = &'a str>,
    k: usize,
) -> Vec<String> {
    let prefix = |c: &str| {
        name.chars()
            .zip(c.chars())
            .take_while(|(a, b)| a == b)
            .count()
    };
    let mut scored: Vec<(usize, std::cmp::Reverse<usize>, usize, usize, &str)> = candidates
        .into_iter()
        .enumerate()
        .map(|(i, c)| {
            let len_diff = name.chars().count().abs_diff(c.chars().count());
            (
                edit_distance(name, c),
                std::cmp::Reverse(prefix(c)),
                len_diff,
                i,
                c,
            )
        })
        .collect();
    scored.sort_unstable();
    scored
        .into_iter()
        .take(k)
        .map(|s| s.4.to_string())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-encoded model: ir_version 7, graph { node { output "a" } output { name "b" } },
    /// and an unknown field 99 that must survive.
    fn model() -> Vec<u8> {
        let node = [0x12, 1, b'a'];
        let output = [0x0a, 1, b'b'];
        let mut graph = vec![0x0a, node.len() as u8];
        graph.extend_from_slice(&node);
        graph.extend_from_slice(&[0x62, output.len() as u8]);
        graph.extend_from_slice(&output);
        let mut m = vec![0x08, 7, 0x3a, graph.len() as u8];
        m.extend_from_slice(&graph);
        m.extend_from_slice(&[0x98, 0x06, 42]); // field 99, varint 42
        m
    }

    #[test]
    fn names_are_read_and_an_output_is_appended_keeping_other_fields() {
        let m = model();
        let names = graph_names(&m).unwrap();
        assert_eq!(names.node_outputs, ["a"]);
        assert_eq!(names.outputs, ["b"]);
        let edited = add_graph_outputs(&m, &["a"]).unwrap();
        let names = graph_names(&edited).unwrap();
        assert_eq!(names.outputs, ["b", "a"]);
        assert_eq!(&edited[..2], &m[..2]);
        assert_eq!(&edited[edited.len() - 3..], &[0x98, 0x06, 42]);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bad in [
            &[0xff_u8; 12][..],
            &[0x3a, 0x7f, 1],
            &[0x00],
            b"not a model",
        ] {
            assert!(graph_names(bad).is_err(), "{bad:?}");
            assert!(add_graph_outputs(bad, &["x"]).is_err());
        }
    }

    #[test]
    fn nearest_names_rank_by_edit_distance() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(
            nearest("Relu_2:0", ["Add:0", "Relu_21:0", "Relu_2", "x"], 2),
            ["Relu_21:0", "Relu_2"]
        );
    }
}
