//! A small ONNX writer: a graph builder over the subset of onnx.proto the exported models
//! use, serialised with a hand-written protobuf encoder (no protoc, no prost).

/// ONNX opset of every exported model (19 brings DeformConv).
pub const OPSET: i64 = 19;
/// IR version matching opset 19.
const IR_VERSION: i64 = 9;

/// Tensor element types used here (onnx TensorProto.DataType).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Elem {
    F32 = 1,
    I64 = 7,
}

/// One dimension of a graph input or output: fixed, or named and dynamic.
#[derive(Debug, Clone)]
pub enum Dim {
    Fixed(i64),
    Named(&'static str),
}

/// A node attribute value.
#[derive(Debug, Clone)]
pub enum Attr {
    Int(i64),
    Float(f32),
    Ints(Vec<i64>),
    Str(&'static str),
}

struct Node {
    op: &'static str,
    inputs: Vec<String>,
    outputs: Vec<String>,
    attrs: Vec<(&'static str, Attr)>,
}

struct Init {
    name: String,
    dims: Vec<i64>,
    elem: Elem,
    raw: Vec<u8>,
}

struct ValueInfo {
    name: String,
    elem: Elem,
    dims: Vec<Dim>,
}

/// Builds one graph; value names are generated, initializers are deduplicated by name.
#[derive(Default)]
pub struct Graph {
    nodes: Vec<Node>,
    inits: Vec<Init>,
    inputs: Vec<ValueInfo>,
    outputs: Vec<ValueInfo>,
    next: usize,
    /// Values renamed to a graph output name: later uses of the old name follow the rename.
    renamed: std::collections::HashMap<String, String>,
}

impl Graph {
    pub fn new() -> Self {
        Self::default()
    }

    fn fresh(&mut self, hint: &str) -> String {
        self.next += 1;
        format!("{hint}_{}", self.next)
    }

    /// Declares a graph input and returns its name.
    pub fn input(&mut self, name: &str, elem: Elem, dims: Vec<Dim>) -> String {
        self.inputs.push(ValueInfo { name: name.to_string(), elem, dims });
        name.to_string()
    }

    /// Declares `value` as the graph output `name`. The producing node's output is renamed
    /// (an Identity node would cost a full copy at run time); a graph input or initializer
    /// passed straight through gets an Identity.
    pub fn output(&mut self, name: &str, value: &str, elem: Elem, dims: Vec<Dim>) {
        let value = self.renamed.get(value).cloned().unwrap_or_else(|| value.to_string());
        let value = value.as_str();
        let produced = self.nodes.iter().any(|n| n.outputs.iter().any(|o| o == value));
        let already_output = self.outputs.iter().any(|o| o.name == value);
        if produced && !already_output {
            self.renamed.insert(value.to_string(), name.to_string());
            for n in &mut self.nodes {
                for v in n.inputs.iter_mut().chain(n.outputs.iter_mut()) {
                    if v == value {
                        *v = name.to_string();
                    }
                }
            }
        } else {
            self.nodes.push(Node { op: "Identity", inputs: vec![value.to_string()], outputs: vec![name.to_string()], attrs: vec![] });
        }
        self.outputs.push(ValueInfo { name: name.to_string(), elem, dims });
    }

    /// A float32 constant tensor named `name`; a second call with the same name reuses the first.
    pub fn f32s(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        assert_eq!(dims.iter().product::<usize>(), data.len(), "initializer {name}: shape and data disagree");
        // One tensor per checkpoint key: a block applied to both images shares its weights.
        if self.inits.iter().any(|i| i.name == name) {
            return name.to_string();
        }
        let name = name.to_string();
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.inits.push(Init { name: name.clone(), dims: dims.iter().map(|&d| d as i64).collect(), elem: Elem::F32, raw });
        name
    }

    /// A float32 scalar (rank 0).
    pub fn scalar(&mut self, v: f32) -> String {
        let name = self.fresh("c");
        self.inits.push(Init { name: name.clone(), dims: vec![], elem: Elem::F32, raw: v.to_le_bytes().to_vec() });
        name
    }

    /// An int64 1-D constant.
    pub fn i64s(&mut self, data: &[i64]) -> String {
        let name = self.fresh("i");
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.inits.push(Init { name: name.clone(), dims: vec![data.len() as i64], elem: Elem::I64, raw });
        name
    }

    /// Adds a node with one output and returns the output's name.
    pub fn op(&mut self, op: &'static str, inputs: &[&str], attrs: Vec<(&'static str, Attr)>) -> String {
        self.op_n(op, inputs, attrs, 1).pop().expect("one output")
    }

    /// Adds a node with `n` outputs.
    pub fn op_n(&mut self, op: &'static str, inputs: &[&str], attrs: Vec<(&'static str, Attr)>, n: usize) -> Vec<String> {
        let outputs: Vec<String> = (0..n).map(|_| self.fresh(op)).collect();
        let inputs = inputs.iter().map(|s| self.renamed.get(*s).cloned().unwrap_or_else(|| s.to_string())).collect();
        self.nodes.push(Node { op, inputs, outputs: outputs.clone(), attrs });
        outputs
    }

    /// Serialises the graph as a complete ModelProto.
    pub fn to_model_bytes(&self, graph_name: &str, doc: &str) -> Vec<u8> {
        let mut g = Vec::new();
        for n in &self.nodes {
            let mut nb = Vec::new();
            for i in &n.inputs {
                put_str(&mut nb, 1, i);
            }
            for o in &n.outputs {
                put_str(&mut nb, 2, o);
            }
            put_str(&mut nb, 4, n.op);
            for (name, a) in &n.attrs {
                let mut ab = Vec::new();
                put_str(&mut ab, 1, name);
                match a {
                    Attr::Float(f) => {
                        put_tag(&mut ab, 2, 5);
                        ab.extend_from_slice(&f.to_le_bytes());
                        put_varint_field(&mut ab, 20, 1);
                    }
                    Attr::Int(i) => {
                        put_varint_field(&mut ab, 3, *i as u64);
                        put_varint_field(&mut ab, 20, 2);
                    }
                    Attr::Str(s) => {
                        put_str(&mut ab, 4, s);
                        put_varint_field(&mut ab, 20, 3);
                    }
                    Attr::Ints(v) => {
                        for i in v {
                            put_varint_field(&mut ab, 8, *i as u64);
                        }
                        put_varint_field(&mut ab, 20, 7);
                    }
                }
                put_bytes(&mut nb, 5, &ab);
            }
            put_bytes(&mut g, 1, &nb);
        }
        put_str(&mut g, 2, graph_name);
        for t in &self.inits {
            let mut tb = Vec::new();
            for d in &t.dims {
                put_varint_field(&mut tb, 1, *d as u64);
            }
            put_varint_field(&mut tb, 2, t.elem as u64);
            put_str(&mut tb, 8, &t.name);
            put_bytes(&mut tb, 9, &t.raw);
            put_bytes(&mut g, 5, &tb);
        }
        put_str(&mut g, 10, doc);
        for (field, list) in [(11u32, &self.inputs), (12, &self.outputs)] {
            for v in list {
                put_bytes(&mut g, field, &value_info(v));
            }
        }
        let mut m = Vec::new();
        put_varint_field(&mut m, 1, IR_VERSION as u64);
        put_str(&mut m, 2, "plumb-model-export");
        put_str(&mut m, 3, env!("CARGO_PKG_VERSION"));
        put_bytes(&mut m, 7, &g);
        let mut opset = Vec::new();
        put_str(&mut opset, 1, "");
        put_varint_field(&mut opset, 2, OPSET as u64);
        put_bytes(&mut m, 8, &opset);
        m
    }
}

fn value_info(v: &ValueInfo) -> Vec<u8> {
    let mut shape = Vec::new();
    for d in &v.dims {
        let mut db = Vec::new();
        match d {
            Dim::Fixed(n) => put_varint_field(&mut db, 1, *n as u64),
            Dim::Named(s) => put_str(&mut db, 2, s),
        }
        put_bytes(&mut shape, 1, &db);
    }
    let mut tensor = Vec::new();
    put_varint_field(&mut tensor, 1, v.elem as u64);
    put_bytes(&mut tensor, 2, &shape);
    let mut ty = Vec::new();
    put_bytes(&mut ty, 1, &tensor);
    let mut out = Vec::new();
    put_str(&mut out, 1, &v.name);
    put_bytes(&mut out, 2, &ty);
    out
}

fn put_varint(b: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        b.push((v as u8) | 0x80);
        v >>= 7;
    }
    b.push(v as u8);
}

fn put_tag(b: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(b, ((field as u64) << 3) | wire as u64);
}

fn put_varint_field(b: &mut Vec<u8>, field: u32, v: u64) {
    put_tag(b, field, 0);
    put_varint(b, v);
}

fn put_bytes(b: &mut Vec<u8>, field: u32, data: &[u8]) {
    put_tag(b, field, 2);
    put_varint(b, data.len() as u64);
    b.extend_from_slice(data);
}

fn put_str(b: &mut Vec<u8>, field: u32, s: &str) {
    put_bytes(b, field, s.as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_encode_like_protobuf() {
        let mut b = Vec::new();
        put_varint(&mut b, 300);
        assert_eq!(b, [0xac, 0x02]);
        let mut b = Vec::new();
        put_varint(&mut b, (-1i64) as u64);
        assert_eq!(b.len(), 10);
    }

    #[test]
    fn model_starts_with_ir_version_and_names_its_nodes() {
        let mut g = Graph::new();
        let x = g.input("x", Elem::F32, vec![Dim::Named("n")]);
        let y = g.op("Relu", &[&x], vec![]);
        g.output("y", &y, Elem::F32, vec![Dim::Named("n")]);
        let bytes = g.to_model_bytes("t", "");
        assert_eq!(&bytes[..2], &[0x08, 9]);
        assert!(bytes.windows(4).any(|w| w == b"Relu"));
    }

    #[test]
    fn outputs_rename_their_producer_and_later_uses_follow() {
        let mut g = Graph::new();
        let x = g.input("x", Elem::F32, vec![Dim::Named("n")]);
        let y = g.op("Relu", &[&x], vec![]);
        g.output("relu_out", &y, Elem::F32, vec![Dim::Named("n")]);
        let z = g.op("Sigmoid", &[&y], vec![]);
        g.output("sig_out", &z, Elem::F32, vec![Dim::Named("n")]);
        g.output("x_again", &x, Elem::F32, vec![Dim::Named("n")]);
        assert_eq!(g.nodes[0].outputs, ["relu_out"]);
        assert_eq!(g.nodes[1].inputs, ["relu_out"]);
        assert_eq!(g.nodes[1].outputs, ["sig_out"]);
        assert_eq!(g.nodes[2].op, "Identity", "an input passed through needs a node");
    }
}
