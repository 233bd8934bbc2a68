//! A small ONNX graph builder over the `onnx-protobuf` messages (onnx.proto, written with the
//! `protobuf` runtime): float tensors, the handful of operators an exported policy needs, and
//! the model's metadata. `warl export` uses it; nothing here knows about policies.

use onnx_protobuf::attribute_proto::AttributeType;
use onnx_protobuf::tensor_proto::DataType;
use onnx_protobuf::tensor_shape_proto::{dimension, Dimension};
use onnx_protobuf::type_proto::{self, Tensor as TensorType};
use onnx_protobuf::{
    AttributeProto, GraphProto, Message, ModelProto, NodeProto, OperatorSetIdProto,
    StringStringEntryProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

/// The default-domain opset the graph is written for (>= 13: `Clip` takes its bounds as
/// inputs).
pub const OPSET: i64 = 17;
/// ONNX IR version 8 goes with opset 17 (onnx 1.12+; onnxruntime >= 1.12, tract).
pub const IR_VERSION: i64 = 8;

/// A tensor dimension of an input or output: fixed, or named (the batch).
#[derive(Debug, Clone)]
pub enum Dim {
    Fixed(usize),
    Named(&'static str),
}

/// Nodes, constants and the graph's inputs and outputs, in the order added.
#[derive(Default)]
pub struct GraphBuilder {
    graph: GraphProto,
    next: usize,
}

fn value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
    let mut shape = TensorShapeProto::new();
    for d in dims {
        let mut dim = Dimension::new();
        dim.value = Some(match d {
            Dim::Fixed(n) => dimension::Value::DimValue(*n as i64),
            Dim::Named(s) => dimension::Value::DimParam((*s).to_string()),
        });
        shape.dim.push(dim);
    }
    let mut tt = TensorType::new();
    tt.elem_type = DataType::FLOAT as i32;
    tt.shape = Some(shape).into();
    let mut ty = TypeProto::new();
    ty.value = Some(type_proto::Value::TensorType(tt));
    let mut v = ValueInfoProto::new();
    v.name = name.to_string();
    v.type_ = Some(ty).into();
    v
}

impl GraphBuilder {
    pub fn new(name: &str) -> Self {
        let mut b = Self::default();
        b.graph.name = name.to_string();
        b
    }

    /// A graph input of f32 values.
    pub fn input(&mut self, name: &str, dims: &[Dim], doc: &str) -> String {
        let mut v = value_info(name, dims);
        v.doc_string = doc.to_string();
        self.graph.input.push(v);
        name.to_string()
    }

    /// Marks `value` as a graph output named `name` (through an Identity when they differ).
    pub fn output(&mut self, value: &str, name: &str, dims: &[Dim], doc: &str) {
        if value != name {
            self.node_named("Identity", &[value], name, vec![]);
        }
        let mut v = value_info(name, dims);
        v.doc_string = doc.to_string();
        self.graph.output.push(v);
    }

    /// An f32 constant (initializer) of shape `dims`.
    pub fn constant(&mut self, hint: &str, dims: &[usize], values: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), values.len());
        let name = self.fresh(hint);
        let mut t = TensorProto::new();
        t.name = name.clone();
        t.data_type = DataType::FLOAT as i32;
        t.dims = dims.iter().map(|&d| d as i64).collect();
        t.float_data = values.to_vec();
        self.graph.initializer.push(t);
        name
    }

    /// An i64 constant (shapes for `Reshape`).
    pub fn constant_i64(&mut self, hint: &str, values: &[i64]) -> String {
        let name = self.fresh(hint);
        let mut t = TensorProto::new();
        t.name = name.clone();
        t.data_type = DataType::INT64 as i32;
        t.dims = vec![values.len() as i64];
        t.int64_data = values.to_vec();
        self.graph.initializer.push(t);
        name
    }

    /// A node with one output, named after `op`; returns the output's name.
    pub fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.node_named(op, inputs, &out, attrs);
        out
    }

    fn node_named(&mut self, op: &str, inputs: &[&str], out: &str, attrs: Vec<AttributeProto>) {
        let mut n = NodeProto::new();
        n.op_type = op.to_string();
        n.name = format!("{op}_{}", self.graph.node.len());
        n.input = inputs.iter().map(|s| s.to_string()).collect();
        n.output = vec![out.to_string()];
        n.attribute = attrs;
        self.graph.node.push(n);
    }

    fn fresh(&mut self, hint: &str) -> String {
        self.next += 1;
        format!("{hint}_{}", self.next)
    }

    /// The model: this graph, opset [`OPSET`], and `metadata` as `metadata_props`.
    pub fn finish(
        self,
        producer_version: &str,
        doc: &str,
        metadata: &[(String, String)],
    ) -> anyhow::Result<Vec<u8>> {
        let mut m = ModelProto::new();
        m.ir_version = IR_VERSION;
        m.producer_name = "warl".into();
        m.producer_version = producer_version.to_string();
        m.doc_string = doc.to_string();
        let mut opset = OperatorSetIdProto::new();
        opset.domain = String::new();
        opset.version = OPSET;
        m.opset_import.push(opset);
        m.graph = Some(self.graph).into();
        for (k, v) in metadata {
            let mut e = StringStringEntryProto::new();
            e.key = k.clone();
            e.value = v.clone();
            m.metadata_props.push(e);
        }
        Ok(m.write_to_bytes()?)
    }
}

/// A float attribute.
pub fn attr_f(name: &str, f: f32) -> AttributeProto {
    let mut a = AttributeProto::new();
    a.name = name.to_string();
    a.type_ = AttributeType::FLOAT.into();
    a.f = f;
    a
}

/// An integer attribute.
pub fn attr_i(name: &str, i: i64) -> AttributeProto {
    let mut a = AttributeProto::new();
    a.name = name.to_string();
    a.type_ = AttributeType::INT.into();
    a.i = i;
    a
}
