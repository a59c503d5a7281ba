//! A reader for PyTorch `.pth` checkpoints (the zip format of `torch.save` since 1.6) that
//! holds a flat state dict of tensors. No PyTorch, no Python: a stored-only zip reader and
//! the small subset of the pickle protocol that `torch.save(state_dict)` emits.

use std::collections::BTreeMap;
use std::path::Path;

/// Errors reading a checkpoint; each names what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum PthError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// The zip container is malformed or uses a feature this reader does not support.
    #[error("{path}: bad zip container: {reason}")]
    Zip { path: String, reason: String },
    /// The pickled state dict is malformed or uses unsupported opcodes or classes.
    #[error("{path}: bad pickle: {reason}")]
    Pickle { path: String, reason: String },
    /// A tensor's storage is missing or shorter than its shape needs.
    #[error("{path}: tensor {name}: {reason}")]
    Tensor { path: String, name: String, reason: String },
}

/// Element type of a stored tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    F32,
    I64,
}

/// One tensor of a state dict, copied out contiguous (row-major).
#[derive(Debug, Clone)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub dtype: DType,
    /// Values for `DType::F32` (empty for other types).
    pub data: Vec<f32>,
}

impl Tensor {
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// A state dict: parameter name -> tensor, in name order.
pub type StateDict = BTreeMap<String, Tensor>;

/// Reads every tensor of a `.pth` state dict.
pub fn read_state_dict(path: &Path) -> Result<StateDict, PthError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| PthError::Io { path: p.clone(), source })?;
    let zip = Zip::parse(&bytes).map_err(|reason| PthError::Zip { path: p.clone(), reason })?;
    let pkl_name = zip
        .names()
        .find(|n| n.ends_with("/data.pkl") || *n == "data.pkl")
        .ok_or_else(|| PthError::Zip { path: p.clone(), reason: "no data.pkl entry".into() })?
        .to_string();
    let prefix = pkl_name.trim_end_matches("data.pkl").to_string();
    let pkl = zip.entry(&pkl_name).map_err(|reason| PthError::Zip { path: p.clone(), reason })?;
    let root = unpickle(pkl).map_err(|reason| PthError::Pickle { path: p.clone(), reason })?;
    let Value::Dict(items) = root else {
        return Err(PthError::Pickle { path: p, reason: "top-level object is not a dict".into() });
    };
    let mut out = StateDict::new();
    for (k, v) in items {
        let Value::Str(name) = k else { continue };
        let Value::Tensor(t) = v else { continue };
        let tensor_err = |reason: String| PthError::Tensor { path: p.clone(), name: name.clone(), reason };
        let raw = zip.entry(&format!("{prefix}data/{}", t.storage_key)).map_err(&tensor_err)?;
        let elem = match t.dtype {
            DType::F32 => 4,
            DType::I64 => 8,
        };
        let numel: usize = t.shape.iter().product();
        let mut data = Vec::new();
        if t.dtype == DType::F32 {
            data.reserve(numel);
            // Walk the strided view; checkpoints are contiguous but nothing forces that.
            let mut idx = vec![0usize; t.shape.len()];
            for _ in 0..numel {
                let off = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
                let b = raw.get(off * elem..off * elem + 4).ok_or_else(|| tensor_err(format!("storage of {} bytes too short", raw.len())))?;
                data.push(f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
                for d in (0..idx.len()).rev() {
                    idx[d] += 1;
                    if idx[d] < t.shape[d] {
                        break;
                    }
                    idx[d] = 0;
                }
            }
        }
        out.insert(name, Tensor { shape: t.shape, dtype: t.dtype, data });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// zip (stored entries only, which is what torch.save writes)

struct Zip<'a> {
    bytes: &'a [u8],
    entries: Vec<(String, usize, usize)>, // name, local header offset, size
}

fn u16_at(b: &[u8], o: usize) -> Result<u16, String> {
    b.get(o..o + 2).map(|s| u16::from_le_bytes([s[0], s[1]])).ok_or_else(|| "truncated".to_string())
}
fn u32_at(b: &[u8], o: usize) -> Result<u32, String> {
    b.get(o..o + 4).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]])).ok_or_else(|| "truncated".to_string())
}
fn u64_at(b: &[u8], o: usize) -> Result<u64, String> {
    b.get(o..o + 8).map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes"))).ok_or_else(|| "truncated".to_string())
}

impl<'a> Zip<'a> {
    fn parse(bytes: &'a [u8]) -> Result<Self, String> {
        // End of central directory: last occurrence of its signature within the final 64 KiB + 22.
        let start = bytes.len().saturating_sub(65_557);
        let eocd =
            (start..bytes.len().saturating_sub(21)).rev().find(|&i| bytes[i..i + 4] == [0x50, 0x4b, 0x05, 0x06]).ok_or("no end-of-central-directory record")?;
        let mut count = u16_at(bytes, eocd + 10)? as u64;
        let mut cd_off = u32_at(bytes, eocd + 16)? as u64;
        if count == 0xffff || cd_off == 0xffff_ffff {
            // zip64: the locator sits right before the EOCD record.
            let loc = eocd.checked_sub(20).ok_or("zip64 locator missing")?;
            if u32_at(bytes, loc)? != 0x0706_4b50 {
                return Err("zip64 locator missing".into());
            }
            let rec = u64_at(bytes, loc + 8)? as usize;
            if u32_at(bytes, rec)? != 0x0606_4b50 {
                return Err("zip64 record missing".into());
            }
            count = u64_at(bytes, rec + 32)?;
            cd_off = u64_at(bytes, rec + 48)?;
        }
        let mut entries = Vec::with_capacity(count as usize);
        let mut o = cd_off as usize;
        for _ in 0..count {
            if u32_at(bytes, o)? != 0x0201_4b50 {
                return Err("bad central directory entry".into());
            }
            let method = u16_at(bytes, o + 10)?;
            let mut size = u32_at(bytes, o + 24)? as u64;
            let name_len = u16_at(bytes, o + 28)? as usize;
            let extra_len = u16_at(bytes, o + 30)? as usize;
            let comment_len = u16_at(bytes, o + 32)? as usize;
            let mut local = u32_at(bytes, o + 42)? as u64;
            let name = std::str::from_utf8(bytes.get(o + 46..o + 46 + name_len).ok_or("truncated")?).map_err(|_| "entry name is not UTF-8")?.to_string();
            // zip64 extra field carries the real size/offset when the 32-bit ones are saturated.
            let mut e = o + 46 + name_len;
            let extra_end = e + extra_len;
            while e + 4 <= extra_end {
                let id = u16_at(bytes, e)?;
                let len = u16_at(bytes, e + 2)? as usize;
                if id == 1 {
                    let mut f = e + 4;
                    if size == 0xffff_ffff {
                        size = u64_at(bytes, f)?;
                        f += 8;
                        // compressed size follows; equal for stored entries
                        f += 8;
                    }
                    if local == 0xffff_ffff {
                        local = u64_at(bytes, f)?;
                    }
                }
                e += 4 + len;
            }
            if method != 0 {
                return Err(format!("entry {name} is compressed (method {method}); only stored entries are supported"));
            }
            entries.push((name, local as usize, size as usize));
            o = extra_end + comment_len;
        }
        Ok(Zip { bytes, entries })
    }

    fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|(n, _, _)| n.as_str())
    }

    fn entry(&self, name: &str) -> Result<&'a [u8], String> {
        let (_, local, size) = self.entries.iter().find(|(n, _, _)| n == name).ok_or_else(|| format!("no entry {name}"))?;
        if u32_at(self.bytes, *local)? != 0x0403_4b50 {
            return Err(format!("bad local header for {name}"));
        }
        let name_len = u16_at(self.bytes, local + 26)? as usize;
        let extra_len = u16_at(self.bytes, local + 28)? as usize;
        let start = local + 30 + name_len + extra_len;
        self.bytes.get(start..start + size).ok_or_else(|| format!("entry {name} truncated"))
    }
}

// ---------------------------------------------------------------------------------------
// pickle (the opcodes torch.save(state_dict) uses, protocol 2)

#[derive(Debug, Clone)]
struct TensorRef {
    storage_key: String,
    dtype: DType,
    offset: usize,
    shape: Vec<usize>,
    stride: Vec<usize>,
}

#[derive(Debug, Clone)]
enum Value {
    None,
    Bool,
    Int(i64),
    Float,
    Str(String),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Global(String),
    Storage { key: String, dtype: Option<DType> },
    Tensor(TensorRef),
    Mark,
    Other,
}

fn as_usize(v: &Value) -> Result<usize, String> {
    match v {
        Value::Int(i) if *i >= 0 => Ok(*i as usize),
        other => Err(format!("expected a non-negative int, got {other:?}")),
    }
}

fn as_usizes(v: &Value) -> Result<Vec<usize>, String> {
    match v {
        Value::Tuple(items) | Value::List(items) => items.iter().map(as_usize).collect(),
        other => Err(format!("expected a tuple of ints, got {other:?}")),
    }
}

fn unpickle(b: &[u8]) -> Result<Value, String> {
    let mut stack: Vec<Value> = Vec::new();
    let mut memo: BTreeMap<u32, Value> = BTreeMap::new();
    let mut i = 0usize;
    let take = |i: &mut usize, n: usize| -> Result<&[u8], String> {
        let s = b.get(*i..*i + n).ok_or("truncated pickle")?;
        *i += n;
        Ok(s)
    };
    let pop_mark = |stack: &mut Vec<Value>| -> Result<Vec<Value>, String> {
        let m = stack.iter().rposition(|v| matches!(v, Value::Mark)).ok_or("MARK not found")?;
        let items = stack.split_off(m + 1);
        stack.pop();
        Ok(items)
    };
    loop {
        let op = *b.get(i).ok_or("pickle ends without STOP")?;
        i += 1;
        match op {
            0x80 => {
                take(&mut i, 1)?; // PROTO
            }
            b'.' => return stack.pop().ok_or_else(|| "empty stack at STOP".to_string()),
            b'(' => stack.push(Value::Mark),
            b')' => stack.push(Value::Tuple(vec![])),
            b']' => stack.push(Value::List(vec![])),
            b'}' => stack.push(Value::Dict(vec![])),
            b'N' => stack.push(Value::None),
            0x88 => stack.push(Value::Bool),
            0x89 => stack.push(Value::Bool),
            b'K' => {
                let v = take(&mut i, 1)?[0];
                stack.push(Value::Int(v as i64));
            }
            b'M' => {
                let s = take(&mut i, 2)?;
                stack.push(Value::Int(u16::from_le_bytes([s[0], s[1]]) as i64));
            }
            b'J' => {
                let s = take(&mut i, 4)?;
                stack.push(Value::Int(i32::from_le_bytes([s[0], s[1], s[2], s[3]]) as i64));
            }
            0x8a => {
                // LONG1
                let n = take(&mut i, 1)?[0] as usize;
                let s = take(&mut i, n)?;
                if n > 8 {
                    return Err("LONG1 wider than 64 bits".into());
                }
                let mut buf = if s.last().is_some_and(|x| x & 0x80 != 0) { [0xffu8; 8] } else { [0u8; 8] };
                buf[..n].copy_from_slice(s);
                stack.push(Value::Int(i64::from_le_bytes(buf)));
            }
            b'G' => {
                take(&mut i, 8)?;
                stack.push(Value::Float);
            }
            b'X' => {
                let s = take(&mut i, 4)?;
                let n = u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize;
                let s = take(&mut i, n)?;
                stack.push(Value::Str(String::from_utf8(s.to_vec()).map_err(|_| "string is not UTF-8")?));
            }
            b'c' => {
                let rest = &b[i..];
                let nl1 = rest.iter().position(|&c| c == b'\n').ok_or("bad GLOBAL")?;
                let nl2 = rest[nl1 + 1..].iter().position(|&c| c == b'\n').ok_or("bad GLOBAL")?;
                let module = String::from_utf8_lossy(&rest[..nl1]).to_string();
                let name = String::from_utf8_lossy(&rest[nl1 + 1..nl1 + 1 + nl2]).to_string();
                i += nl1 + nl2 + 2;
                stack.push(Value::Global(format!("{module}.{name}")));
            }
            b'q' => {
                let k = take(&mut i, 1)?[0] as u32;
                memo.insert(k, stack.last().ok_or("BINPUT on empty stack")?.clone());
            }
            b'r' => {
                let s = take(&mut i, 4)?;
                let k = u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
                memo.insert(k, stack.last().ok_or("LONG_BINPUT on empty stack")?.clone());
            }
            b'h' => {
                let k = take(&mut i, 1)?[0] as u32;
                stack.push(memo.get(&k).ok_or("BINGET of unknown memo")?.clone());
            }
            b'j' => {
                let s = take(&mut i, 4)?;
                let k = u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
                stack.push(memo.get(&k).ok_or("LONG_BINGET of unknown memo")?.clone());
            }
            b't' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::Tuple(items));
            }
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                if stack.len() < n {
                    return Err("TUPLEn on short stack".into());
                }
                let items = stack.split_off(stack.len() - n);
                stack.push(Value::Tuple(items));
            }
            b'e' => {
                let items = pop_mark(&mut stack)?;
                match stack.last_mut() {
                    Some(Value::List(l)) => l.extend(items),
                    _ => return Err("APPENDS without a list".into()),
                }
            }
            b'a' => {
                let v = stack.pop().ok_or("APPEND on empty stack")?;
                match stack.last_mut() {
                    Some(Value::List(l)) => l.push(v),
                    _ => return Err("APPEND without a list".into()),
                }
            }
            b's' => {
                let v = stack.pop().ok_or("SETITEM on empty stack")?;
                let k = stack.pop().ok_or("SETITEM on empty stack")?;
                match stack.last_mut() {
                    Some(Value::Dict(d)) => d.push((k, v)),
                    _ => return Err("SETITEM without a dict".into()),
                }
            }
            b'u' => {
                let items = pop_mark(&mut stack)?;
                if items.len() % 2 != 0 {
                    return Err("SETITEMS with an odd item count".into());
                }
                let Some(Value::Dict(d)) = stack.last_mut() else {
                    return Err("SETITEMS without a dict".into());
                };
                let mut it = items.into_iter();
                while let (Some(k), Some(v)) = (it.next(), it.next()) {
                    d.push((k, v));
                }
            }
            b'Q' => {
                // BINPERSID: ('storage', storage_type, key, location, numel)
                let pid = stack.pop().ok_or("BINPERSID on empty stack")?;
                let Value::Tuple(t) = pid else { return Err("persistent id is not a tuple".into()) };
                let dtype = match t.get(1) {
                    Some(Value::Global(g)) if g == "torch.FloatStorage" => Some(DType::F32),
                    Some(Value::Global(g)) if g == "torch.LongStorage" => Some(DType::I64),
                    _ => None,
                };
                let key = match t.get(2) {
                    Some(Value::Str(s)) => s.clone(),
                    _ => return Err("persistent id without a storage key".into()),
                };
                stack.push(Value::Storage { key, dtype });
            }
            b'R' => {
                let args = stack.pop().ok_or("REDUCE on empty stack")?;
                let func = stack.pop().ok_or("REDUCE on empty stack")?;
                let Value::Tuple(args) = args else { return Err("REDUCE args are not a tuple".into()) };
                let v = match func {
                    Value::Global(g) if g == "collections.OrderedDict" => Value::Dict(vec![]),
                    Value::Global(g) if g == "torch._utils._rebuild_tensor_v2" => {
                        let Some(Value::Storage { key, dtype }) = args.first() else {
                            return Err("_rebuild_tensor_v2 without a storage".into());
                        };
                        let dtype = dtype.ok_or_else(|| format!("storage {key} has an unsupported type"))?;
                        Value::Tensor(TensorRef {
                            storage_key: key.clone(),
                            dtype,
                            offset: as_usize(args.get(1).ok_or("missing offset")?)?,
                            shape: as_usizes(args.get(2).ok_or("missing size")?)?,
                            stride: as_usizes(args.get(3).ok_or("missing stride")?)?,
                        })
                    }
                    _ => Value::Other,
                };
                stack.push(v);
            }
            b'b' => {
                // BUILD: state applied to the object below; a state dict's metadata, ignored.
                stack.pop().ok_or("BUILD on empty stack")?;
            }
            other => return Err(format!("unsupported pickle opcode 0x{other:02x} at byte {}", i - 1)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpickles_an_ordered_dict_of_ints() {
        // pickle.dumps(collections.OrderedDict(a=1, b=(2, 300)), protocol=2)
        let p: &[u8] = b"\x80\x02ccollections\nOrderedDict\nq\x00)Rq\x01(X\x01\x00\x00\x00aq\x02K\x01X\x01\x00\x00\x00bq\x03K\x02M,\x01\x86q\x04u.";
        let Value::Dict(d) = unpickle(p).unwrap() else { panic!("not a dict") };
        assert_eq!(d.len(), 2);
        assert!(matches!(&d[1].1, Value::Tuple(t) if matches!(t[1], Value::Int(300))));
    }

    #[test]
    fn rejects_garbage() {
        assert!(unpickle(b"\x80\x02\xff").is_err());
        assert!(unpickle(b"").is_err());
        assert!(Zip::parse(b"not a zip at all, just bytes").is_err());
    }
}
