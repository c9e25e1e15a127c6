//! The part of the ONNX file format the native evaluator reads: a model's graph, its nodes
//! (operator, inputs, attributes) and its initializers (the weights), decoded with `prost` from
//! the protobuf messages of `onnx.proto` (field numbers as published by the ONNX project; fields
//! not listed here are skipped by the decoder).

use crate::{NenvError, Result};
use prost::Message;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
}

#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
}

#[derive(Clone, PartialEq, Message)]
pub(crate) struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    #[prost(string, tag = "4")]
    pub op_type: String,
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub(crate) struct AttributeProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(float, tag = "2")]
    pub f: f32,
    #[prost(int64, tag = "3")]
    pub i: i64,
}

#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(float, repeated, tag = "4")]
    float_data: Vec<f32>,
    #[prost(string, tag = "8")]
    name: String,
    #[prost(bytes = "vec", tag = "9")]
    raw_data: Vec<u8>,
    #[prost(int32, tag = "14")]
    data_location: i32,
}

/// `TensorProto.DataType.FLOAT`.
const FLOAT: i32 = 1;
/// `TensorProto.DataLocation.EXTERNAL`.
const EXTERNAL: i32 = 1;

/// A float32 weight tensor: its shape and values (row-major, as ONNX stores them).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Tensor {
    pub dims: Vec<usize>,
    pub data: Vec<f32>,
}

/// The weights and nodes of one ONNX file.
pub(crate) struct OnnxGraph {
    pub path: PathBuf,
    pub nodes: Vec<NodeProto>,
    weights: HashMap<String, Tensor>,
}

impl OnnxGraph {
    /// Decodes `bytes` (the content of `path`). Non-float initializers are ignored (the graphs
    /// keep integer constants there); a float one stored outside the file is an error.
    pub fn decode(path: &Path, bytes: &[u8]) -> Result<OnnxGraph> {
        let bad = |why: String| NenvError::format(path, why);
        let model = ModelProto::decode(bytes)
            .map_err(|e| bad(format!("not an ONNX model (protobuf: {e})")))?;
        let graph = model
            .graph
            .ok_or_else(|| bad("the ONNX model has no graph".into()))?;
        let mut weights = HashMap::new();
        for t in graph.initializer {
            if t.data_type != FLOAT {
                continue;
            }
            if t.data_location == EXTERNAL {
                return Err(bad(format!(
                    "initializer `{}` is stored in an external file, which is not supported",
                    t.name
                )));
            }
            let dims = t
                .dims
                .iter()
                .map(|&d| usize::try_from(d))
                .collect::<std::result::Result<Vec<usize>, _>>()
                .map_err(|_| bad(format!("initializer `{}` has shape {:?}", t.name, t.dims)))?;
            let n = dims
                .iter()
                .try_fold(1usize, |a, &d| a.checked_mul(d))
                .ok_or_else(|| bad(format!("initializer `{}` is too large", t.name)))?;
            let data: Vec<f32> = if !t.raw_data.is_empty() {
                if t.raw_data.len() != 4 * n {
                    return Err(bad(format!(
                        "initializer `{}` of shape {dims:?} holds {} bytes, expected {}",
                        t.name,
                        t.raw_data.len(),
                        4 * n
                    )));
                }
                t.raw_data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect()
            } else {
                if t.float_data.len() != n {
                    return Err(bad(format!(
                        "initializer `{}` of shape {dims:?} holds {} values, expected {n}",
                        t.name,
                        t.float_data.len()
                    )));
                }
                t.float_data
            };
            weights.insert(t.name, Tensor { dims, data });
        }
        Ok(OnnxGraph {
            path: path.to_path_buf(),
            nodes: graph.node,
            weights,
        })
    }

    /// The float32 initializer `name`, which must have shape `dims`.
    pub fn weight(&self, name: &str, dims: &[usize]) -> Result<&Tensor> {
        let t = self.weights.get(name).ok_or_else(|| {
            NenvError::format(
                &self.path,
                format!("no float32 initializer `{name}` (expected shape {dims:?})"),
            )
        })?;
        if t.dims != dims {
            return Err(NenvError::format(
                &self.path,
                format!(
                    "initializer `{name}` has shape {:?}, expected {dims:?}",
                    t.dims
                ),
            ));
        }
        // A weight that is NaN or infinite makes every output it reaches NaN: refused at load.
        let bad = t.data.iter().filter(|x| !x.is_finite()).count();
        if bad > 0 {
            return Err(NenvError::format(
                &self.path,
                format!(
                    "initializer `{name}` holds {bad} of {} values that are NaN or infinite",
                    t.data.len()
                ),
            ));
        }
        Ok(t)
    }

    /// Float32 values over all the initializers: no layer count or width a model's config
    /// states can exceed it, so sizes are checked against it before anything is allocated.
    pub fn float_count(&self) -> usize {
        self.weights.values().map(|t| t.data.len()).sum()
    }

    /// The prefix the exporter put before the parameter names (`flow.`, `inner.siren.` ...): the
    /// part before `suffix` of the one float32 initializer whose name ends with it.
    pub fn prefix_of(&self, suffix: &str) -> Result<String> {
        let mut found = self
            .weights
            .keys()
            .filter_map(|k| k.strip_suffix(suffix))
            .filter(|p| p.is_empty() || p.ends_with('.'));
        match (found.next(), found.next()) {
            (Some(p), None) => Ok(p.to_string()),
            (None, _) => Err(NenvError::format(
                &self.path,
                format!("no float32 initializer named `...{suffix}`"),
            )),
            (Some(_), Some(_)) => Err(NenvError::format(
                &self.path,
                format!("several float32 initializers are named `...{suffix}`"),
            )),
        }
    }

    /// The shape of the float32 initializer `name`, if there is one.
    pub fn weight_dims(&self, name: &str) -> Option<&[usize]> {
        self.weights.get(name).map(|t| t.dims.as_slice())
    }

    /// The first node of type `op` whose input `index` is `input`.
    pub fn node_with_input(&self, op: &str, index: usize, input: &str) -> Option<&NodeProto> {
        self.nodes
            .iter()
            .find(|n| n.op_type == op && n.input.get(index).map(String::as_str) == Some(input))
    }
}

impl NodeProto {
    /// A float attribute, or `default` when the node does not set it.
    pub fn float_attr(&self, name: &str, default: f32) -> f32 {
        self.attribute
            .iter()
            .find(|a| a.name == name)
            .map_or(default, |a| a.f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_and_truncated_files_are_errors() {
        let p = Path::new("x.onnx");
        let e = OnnxGraph::decode(p, b"\xff\xff\xff\xff not protobuf")
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("x.onnx") && e.contains("not an ONNX model"),
            "{e}"
        );
        // An empty message decodes but has no graph.
        let e = OnnxGraph::decode(p, b"").err().unwrap().to_string();
        assert!(e.contains("no graph"), "{e}");
    }

    #[test]
    fn raw_and_listed_float_data_decode_and_shapes_are_checked() {
        let t1 = TensorProto {
            dims: vec![2, 1],
            data_type: FLOAT,
            float_data: vec![],
            name: "a".into(),
            raw_data: [1.5f32, -2.0]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            data_location: 0,
        };
        let t2 = TensorProto {
            dims: vec![3],
            data_type: FLOAT,
            float_data: vec![1.0, 2.0, 3.0],
            name: "b".into(),
            raw_data: vec![],
            data_location: 0,
        };
        let bytes = ModelProto {
            graph: Some(GraphProto {
                node: vec![],
                initializer: vec![t1, t2],
            }),
        }
        .encode_to_vec();
        let g = OnnxGraph::decode(Path::new("m.onnx"), &bytes).unwrap();
        assert_eq!(g.weight("a", &[2, 1]).unwrap().data, [1.5, -2.0]);
        assert_eq!(g.weight("b", &[3]).unwrap().data, [1.0, 2.0, 3.0]);
        let e = g.weight("b", &[1, 3]).unwrap_err().to_string();
        assert!(e.contains("m.onnx") && e.contains("[3]"), "{e}");
        assert!(g.weight("c", &[1]).is_err());
        assert_eq!(g.float_count(), 5);
    }

    #[test]
    fn weights_that_are_not_finite_are_refused() {
        let t = |name: &str, v: f32| TensorProto {
            dims: vec![2],
            data_type: FLOAT,
            float_data: vec![1.0, v],
            name: name.into(),
            raw_data: vec![],
            data_location: 0,
        };
        let bytes = ModelProto {
            graph: Some(GraphProto {
                node: vec![],
                initializer: vec![
                    t("nan", f32::NAN),
                    t("inf", f32::NEG_INFINITY),
                    t("ok", 2.0),
                ],
            }),
        }
        .encode_to_vec();
        let g = OnnxGraph::decode(Path::new("w.onnx"), &bytes).unwrap();
        for name in ["nan", "inf"] {
            let e = g.weight(name, &[2]).unwrap_err().to_string();
            assert!(
                e.contains("w.onnx")
                    && e.contains(&format!(
                        "`{name}` holds 1 of 2 values that are NaN or infinite"
                    )),
                "{e}"
            );
        }
        assert_eq!(g.weight("ok", &[2]).unwrap().data, [1.0, 2.0]);
    }
}
