//! The ONNX file format's messages that an exported model uses and an imported one is read
//! from, as prost encodes them (field numbers from the ONNX specification's `onnx.proto`), and
//! the few builders and readers around them. No knowledge of networks: `graph` turns a network
//! into these and these into a network.

use prost::Message;

/// The IR version and operator set exported models declare.
pub const IR_VERSION: i64 = 8;
pub const OPSET: i64 = 17;

#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    #[prost(string, tag = "2")]
    pub producer_name: String,
    #[prost(string, tag = "3")]
    pub producer_version: String,
    #[prost(string, tag = "6")]
    pub doc_string: String,
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    pub domain: String,
    #[prost(int64, tag = "2")]
    pub version: i64,
}

#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    pub key: String,
    #[prost(string, tag = "2")]
    pub value: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    pub name: String,
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

impl ModelProto {
    /// The model a `.onnx` file's bytes hold.
    pub fn from_bytes(bytes: &[u8]) -> Result<ModelProto, prost::DecodeError> {
        ModelProto::decode(bytes)
    }

    /// The version of the default (`ai.onnx`) operator set the model imports.
    pub fn default_opset(&self) -> Option<i64> {
        self.opset_import.iter().find(|o| o.domain.is_empty() || o.domain == "ai.onnx").map(|o| o.version)
    }
}

#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    #[prost(string, tag = "3")]
    pub name: String,
    #[prost(string, tag = "4")]
    pub op_type: String,
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
    /// The operator set's domain; empty for ONNX's own.
    #[prost(string, tag = "7")]
    pub domain: String,
}

impl NodeProto {
    /// The attribute `name`, if the node has it.
    pub fn attribute(&self, name: &str) -> Option<&AttributeProto> {
        self.attribute.iter().find(|a| a.name == name)
    }
}

/// `AttributeProto.type`'s values for the kinds exported models use.
pub mod attribute_type {
    pub const FLOAT: i32 = 1;
    pub const INT: i32 = 2;
    pub const STRING: i32 = 3;
    pub const TENSOR: i32 = 4;
    pub const FLOATS: i32 = 6;
    pub const INTS: i32 = 7;
}

#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(float, tag = "2")]
    pub f: f32,
    #[prost(int64, tag = "3")]
    pub i: i64,
    #[prost(bytes = "vec", tag = "4")]
    pub s: Vec<u8>,
    #[prost(message, optional, tag = "5")]
    pub t: Option<TensorProto>,
    #[prost(float, repeated, tag = "7")]
    pub floats: Vec<f32>,
    #[prost(int64, repeated, tag = "8")]
    pub ints: Vec<i64>,
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

impl AttributeProto {
    pub fn float(name: &str, f: f32) -> AttributeProto {
        AttributeProto { name: name.into(), f, r#type: attribute_type::FLOAT, ..Default::default() }
    }
    pub fn int(name: &str, i: i64) -> AttributeProto {
        AttributeProto { name: name.into(), i, r#type: attribute_type::INT, ..Default::default() }
    }
    pub fn ints(name: &str, ints: &[i64]) -> AttributeProto {
        AttributeProto { name: name.into(), ints: ints.to_vec(), r#type: attribute_type::INTS, ..Default::default() }
    }
}

/// `TensorProto.data_type`'s values for the element types exported models use.
pub mod data_type {
    pub const FLOAT: i32 = 1;
    pub const INT32: i32 = 6;
    pub const INT64: i32 = 7;
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    #[prost(float, repeated, tag = "4")]
    pub float_data: Vec<f32>,
    #[prost(int32, repeated, tag = "5")]
    pub int32_data: Vec<i32>,
    #[prost(int64, repeated, tag = "7")]
    pub int64_data: Vec<i64>,
    #[prost(string, tag = "8")]
    pub name: String,
    /// Little-endian element bytes.
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
    /// Where the values are stored: 0 in this message, 1 in a file beside the model.
    #[prost(int32, tag = "14")]
    pub data_location: i32,
}

impl TensorProto {
    pub fn floats(name: &str, dims: &[usize], values: &[f32]) -> TensorProto {
        TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: data_type::FLOAT,
            name: name.into(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        }
    }
    pub fn int64s(name: &str, values: &[i64]) -> TensorProto {
        TensorProto {
            dims: vec![values.len() as i64],
            data_type: data_type::INT64,
            name: name.into(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        }
    }

    /// Its dimensions, refusing a negative one.
    pub fn shape(&self) -> Result<Vec<usize>, String> {
        self.dims.iter().map(|&d| usize::try_from(d).map_err(|_| format!("dimension {d}"))).collect()
    }

    /// Its values as f32 (a float tensor, stored in the message).
    pub fn to_f32(&self) -> Result<Vec<f32>, String> {
        if self.data_location != 0 {
            return Err("its values are in an external file (save the model with its weights inside)".into());
        }
        if self.data_type != data_type::FLOAT {
            return Err(format!("element type {} (floats, type 1, are read)", self.data_type));
        }
        let values = if self.raw_data.is_empty() {
            self.float_data.clone()
        } else {
            self.raw_data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
        };
        self.checked_len(values)
    }

    /// Its values as i64 (an int64 or int32 tensor, such as a Reshape's shape).
    pub fn to_i64(&self) -> Result<Vec<i64>, String> {
        if self.data_location != 0 {
            return Err("its values are in an external file".into());
        }
        let values = match (self.data_type, self.raw_data.is_empty()) {
            (data_type::INT64, true) => self.int64_data.clone(),
            (data_type::INT64, false) => {
                self.raw_data.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes"))).collect()
            }
            (data_type::INT32, true) => self.int32_data.iter().map(|&v| v as i64).collect(),
            (data_type::INT32, false) => self
                .raw_data
                .chunks_exact(4)
                .map(|b| i32::from_le_bytes(b.try_into().expect("4 bytes")) as i64)
                .collect(),
            (other, _) => return Err(format!("element type {other} (integers, types 6 and 7, are read)")),
        };
        self.checked_len(values)
    }

    fn checked_len<T>(&self, values: Vec<T>) -> Result<Vec<T>, String> {
        let expected: usize = self.shape()?.iter().product();
        if values.len() != expected {
            return Err(format!("{} values for dimensions {:?}", values.len(), self.dims));
        }
        Ok(values)
    }
}

#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

impl ValueInfoProto {
    /// Its dimensions, a symbolic or unknown one as `None`.
    pub fn dims(&self) -> Vec<Option<i64>> {
        let shape = self.r#type.as_ref().and_then(|t| t.tensor_type.as_ref()).and_then(|t| t.shape.as_ref());
        shape.map_or_else(Vec::new, |s| s.dim.iter().map(|d| d.dim_value).collect())
    }

    /// A float tensor `name` whose first axis is the symbolic `batch` and whose others are
    /// `sample`.
    pub fn batched_floats(name: &str, batch: &str, sample: &[usize]) -> ValueInfoProto {
        let mut dim = vec![Dimension { dim_value: None, dim_param: Some(batch.into()) }];
        dim.extend(sample.iter().map(|&d| Dimension { dim_value: Some(d as i64), dim_param: None }));
        let shape = TensorShapeProto { dim };
        let tensor_type = TensorTypeProto { elem_type: data_type::FLOAT, shape: Some(shape) };
        ValueInfoProto { name: name.into(), r#type: Some(TypeProto { tensor_type: Some(tensor_type) }) }
    }
}

impl ModelProto {
    /// The model as the bytes of a `.onnx` file.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.encode_to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values stored as raw little-endian bytes or in the typed fields read alike; a count
    /// that does not fit the dimensions and external data are refused.
    #[test]
    fn tensor_values_read_from_raw_bytes_or_typed_fields() {
        let raw = TensorProto::floats("w", &[2, 2], &[1.0, -2.0, 0.5, 3.0]);
        let typed = TensorProto { raw_data: Vec::new(), float_data: vec![1.0, -2.0, 0.5, 3.0], ..raw.clone() };
        assert_eq!(raw.to_f32().unwrap(), typed.to_f32().unwrap());
        let short = TensorProto { float_data: vec![1.0], ..typed.clone() };
        assert!(short.to_f32().unwrap_err().contains("1 values"));
        let external = TensorProto { data_location: 1, ..raw.clone() };
        assert!(external.to_f32().unwrap_err().contains("external"));
        assert!(TensorProto::int64s("s", &[0, -1]).to_f32().unwrap_err().contains("element type 7"));
        let shape = TensorProto::int64s("s", &[0, -1]);
        assert_eq!(shape.to_i64().unwrap(), [0, -1]);
        let typed = TensorProto { raw_data: Vec::new(), int64_data: vec![0, -1], ..shape.clone() };
        assert_eq!(typed.to_i64().unwrap(), [0, -1]);
        let int32 = TensorProto { data_type: data_type::INT32, raw_data: Vec::new(), int32_data: vec![4, -1], ..shape };
        assert_eq!(int32.to_i64().unwrap(), [4, -1]);
    }

    /// A model's bytes read back as the model; its default opset found under either spelling.
    #[test]
    fn a_model_reads_back_with_its_opset() {
        let model = ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: "ai.onnx".into(), version: 13 }],
            ..Default::default()
        };
        let back = ModelProto::from_bytes(&model.to_bytes()).unwrap();
        assert_eq!(back, model);
        assert_eq!(back.default_opset(), Some(13));
        assert!(ModelProto::from_bytes(b"not a model at all").is_err());
    }
}
