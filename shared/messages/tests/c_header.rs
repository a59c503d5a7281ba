//! Keeps `include/plumb_messages.h` (and the ctypes structs of tools/plumb_pose_client.py)
//! identical to the Rust messages.
//!
//! The test lists every message layout (size, alignment, and per field its offset, size and
//! type) and every constant (codes, flags, limits, type names, service names, prefix) from the
//! Rust definitions, generates a C program that prints the same facts from the header, compiles
//! it with the system C compiler (`$CC`, else `cc`), runs it and compares line by line.
//!
//! It fails when a field is added, moved, resized or retyped on either side, when a code or
//! constant differs, or when one side has a constant the other lacks:
//! - a Rust field missing from the lists below does not compile (the lists destructure each
//!   struct exhaustively); a C field missing or renamed does not compile in the C program;
//! - a field added to the C struct only changes its size; a type swapped for another of the
//!   same size (float for uint32_t) is caught by the `type` line (C11 `_Generic`);
//! - every `enum` code is taken from `ALL`, every `pub const` of `src/*.rs` must be listed here,
//!   and every `#define PLUMB_*` of the header must be one of the facts.
//!
//! The Python client's `--layout` prints the same facts from its ctypes structs (and its type
//! names, defaults and limits); the last test compares them too.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use plumb_messages::services::{DEFAULT_PREFIX, ServiceNames, limits};
use plumb_messages::*;

const HEADER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/include/plumb_messages.h");
const SOURCES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/src");

/// Macros of the header that are not message facts.
const HEADER_HELPERS: [&str; 3] = ["PLUMB_MESSAGES_H", "PLUMB_STATIC_ASSERT", "PLUMB_ALIGNOF"];

// ---- what the Rust side says ---------------------------------------------------------------

/// The C spelling of a field's type: `uint32_t`, `double[36]`, `PlumbCounters`.
trait CType {
    fn c_type() -> String;
}

macro_rules! c_type {
    ($($rust:ty => $c:literal),+ $(,)?) => {
        $(impl CType for $rust {
            fn c_type() -> String {
                $c.to_string()
            }
        })+
    };
}

c_type!(u32 => "uint32_t", u64 => "uint64_t", f32 => "float", f64 => "double", Counters => "PlumbCounters");

impl<T: CType, const N: usize> CType for [T; N] {
    fn c_type() -> String {
        format!("{}[{N}]", T::c_type())
    }
}

struct Field {
    name: &'static str,
    offset: usize,
    size: usize,
    c_type: String,
    /// Element count when the field is an array.
    array: Option<usize>,
}

struct Layout {
    /// `PoseMsg` in Rust is `PlumbPoseMsg` in C.
    c_name: String,
    size: usize,
    align: usize,
    fields: Vec<Field>,
}

fn field<S, F: CType>(name: &'static str, offset: usize, _get: fn(&S) -> &F) -> Field {
    let c_type = F::c_type();
    let array = c_type.split_once('[').map(|(_, n)| n.trim_end_matches(']').parse().expect("array length"));
    Field { name, offset, size: size_of::<F>(), c_type, array }
}

/// The layout of struct `$ty` with all its fields, in declaration order.
macro_rules! layout {
    ($ty:ident { $($field:ident),+ $(,)? }) => {{
        // Exhaustive: a field added to the Rust struct but not to this list does not compile.
        let _every_field_listed = |m: &$ty| {
            let $ty { $($field: _),+ } = m;
        };
        Layout {
            c_name: concat!("Plumb", stringify!($ty)).to_string(),
            size: size_of::<$ty>(),
            align: align_of::<$ty>(),
            fields: vec![$(field(stringify!($field), core::mem::offset_of!($ty, $field), |m: &$ty| &m.$field)),+],
        }
    }};
}

fn layouts() -> Vec<Layout> {
    vec![
        layout!(FrameHeader { version, format, camera_id, flags, seq, stamp_ns, mono_ns, width, height, stride, exposure_us, intrinsics }),
        layout!(PoseMsg {
            version,
            method,
            status,
            reason,
            flags,
            inliers,
            seq,
            frame_seq,
            stamp_ns,
            capture_mono_ns,
            received_mono_ns,
            published_mono_ns,
            map_id,
            reset_counter,
            position,
            orientation_xyzw,
            covariance,
            confidence,
            latency_ms,
            compute_ms,
        }),
        layout!(FixRequest {
            version,
            frames,
            request_id,
            earliest_stamp_ns,
            deadline_ms,
            prior_mode,
            prior_position,
            prior_orientation_xyzw,
            search_radius_m,
            search_angle_deg,
            max_rot_deg,
            max_trans_m,
        }),
        layout!(FixResponse {
            version,
            kind,
            request_id,
            code,
            frames_done,
            frames_wanted,
            frames_localised,
            map_id,
            stamp_ns,
            position,
            orientation_xyzw,
            covariance,
            spread_rot_deg,
            spread_trans_m,
            inliers_min,
            inliers_total,
            elapsed_ms,
        }),
        layout!(Counters {
            frames_in,
            upstream_gaps,
            overwritten,
            invalid,
            poses_out,
            lost,
            deadline_misses,
            fixes_ok,
            fixes_failed,
            escalations,
            reset_counter,
        }),
        layout!(StatusMsg {
            version,
            state,
            last_reason,
            pid,
            map_id,
            config_hash,
            seq,
            mono_ns,
            counters,
            latency_p50_ms,
            latency_p99_ms,
            latency_max_ms,
            last_frame_age_ms,
            budget_ms,
        }),
    ]
}

/// A constant of the header: its C name, the Rust name it mirrors (for the coverage check of
/// `src/*.rs`), and its value.
struct Constant {
    c_name: String,
    rust_name: String,
    value: Value,
}

enum Value {
    Int(u64),
    Str(String),
}

/// `PixelFormat` -> `PIXEL_FORMAT`, `FrameHeader` -> `FRAME_HEADER`.
fn screaming_snake(camel: &str) -> String {
    let mut out = String::new();
    for (i, c) in camel.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

/// Every code of enum `$ty` as `PLUMB_<ENUM>_<NAME>`.
macro_rules! codes {
    ($out:ident, $($ty:ident),+ $(,)?) => {
        $(for code in $ty::ALL {
            let c_name = format!("PLUMB_{}_{}", screaming_snake(stringify!($ty)), code.name());
            $out.push(Constant { c_name, rust_name: format!("{}::{:?}", stringify!($ty), code), value: Value::Int(*code as u64) });
        })+
    };
}

/// `pub const`s of `module`, each as `PLUMB_<prefix><NAME>`.
macro_rules! consts {
    ($prefix:literal, $module:ident: [$($name:ident),+ $(,)?]) => {
        [$(Constant {
            c_name: concat!("PLUMB_", $prefix, stringify!($name)).to_string(),
            rust_name: stringify!($name).to_string(),
            value: Value::Int($module::$name as u64),
        }),+]
    };
}

fn constants() -> Vec<Constant> {
    let mut out = Vec::new();
    out.extend(consts!("", plumb_messages: [
        VERSION,
        MAX_FRAME_SIDE,
        MAX_FIX_FRAMES,
        MAX_FIX_DEADLINE_MS,
        FRAME_FLAG_INTRINSICS,
        POSE_FLAG_VALID,
        POSE_FLAG_COVARIANCE,
        POSE_FLAG_JUMP,
        POSE_FLAG_PRIOR_USED,
        POSE_FLAG_DEADLINE_MISSED,
        POSE_FLAG_ESCALATING,
    ]));
    out.extend(consts!("LIMIT_", limits: [
        FRAME_SUBSCRIBERS,
        FRAME_BUFFER,
        FRAME_PUBLISHERS,
        POSE_SUBSCRIBERS,
        POSE_BUFFER,
        STATUS_SUBSCRIBERS,
        FIX_CLIENTS,
        FIX_RESPONSES,
        NODES,
    ]));
    codes!(out, PixelFormat, Method, PoseStatus, Reason, ServiceState, FixResponseKind, FixCode, PriorMode);
    for (type_name, _) in TYPE_NAMES {
        let short = type_name.strip_prefix("plumb.").and_then(|n| n.strip_suffix(".v1")).expect("plumb.<Name>.v1");
        out.push(Constant {
            c_name: format!("PLUMB_TYPE_NAME_{}", screaming_snake(short)),
            rust_name: "TYPE_NAMES".into(),
            value: Value::Str(type_name.into()),
        });
    }
    out.push(Constant { c_name: "PLUMB_DEFAULT_PREFIX".into(), rust_name: "DEFAULT_PREFIX".into(), value: Value::Str(DEFAULT_PREFIX.into()) });
    // Destructured so that a service added to `ServiceNames` must be added here.
    let ServiceNames { frames, pose, fix, status } = ServiceNames::default();
    for (name, value) in [("FRAMES", frames), ("POSE", pose), ("FIX", fix), ("STATUS", status)] {
        out.push(Constant { c_name: format!("PLUMB_SERVICE_{name}"), rust_name: "ServiceNames".into(), value: Value::Str(value) });
    }
    out
}

/// The facts as `key=value` lines, the same keys the C program prints.
fn rust_facts(layouts: &[Layout], constants: &[Constant]) -> BTreeMap<String, String> {
    let mut facts = BTreeMap::new();
    for l in layouts {
        facts.insert(format!("{} size", l.c_name), l.size.to_string());
        facts.insert(format!("{} align", l.c_name), l.align.to_string());
        for f in &l.fields {
            facts.insert(format!("{}.{} offset", l.c_name, f.name), f.offset.to_string());
            facts.insert(format!("{}.{} size", l.c_name, f.name), f.size.to_string());
            facts.insert(format!("{}.{} type", l.c_name, f.name), f.c_type.clone());
        }
    }
    for c in constants {
        let value = match &c.value {
            Value::Int(v) => v.to_string(),
            Value::Str(s) => format!("\"{s}\""),
        };
        facts.insert(c.c_name.clone(), value);
    }
    facts
}

// ---- what the C side says ------------------------------------------------------------------

/// A C11 program printing the same facts from the header.
fn c_program(layouts: &[Layout], constants: &[Constant]) -> String {
    let mut c = String::from(
        "#include <stddef.h>\n#include <stdio.h>\n#include \"plumb_messages.h\"\n\n\
         #define MEMBER(T, f) (((T *)0)->f)\n\
         #define C_TYPE(x) _Generic((x), uint32_t: \"uint32_t\", uint64_t: \"uint64_t\", float: \"float\", \
         double: \"double\", PlumbCounters: \"PlumbCounters\", default: \"(another type)\")\n\n\
         int main(void) {\n",
    );
    for l in layouts {
        let t = &l.c_name;
        c += &format!("    printf(\"{t} size=%zu\\n\", sizeof({t}));\n");
        c += &format!("    printf(\"{t} align=%zu\\n\", _Alignof({t}));\n");
        for f in &l.fields {
            let n = f.name;
            c += &format!("    printf(\"{t}.{n} offset=%zu\\n\", offsetof({t}, {n}));\n");
            c += &format!("    printf(\"{t}.{n} size=%zu\\n\", sizeof(MEMBER({t}, {n})));\n");
            c += &match f.array {
                // An array where Rust has a scalar fails to compile; a scalar where Rust has an
                // array prints `(another type)` (the array decays to a pointer).
                Some(_) => format!(
                    "    printf(\"{t}.{n} type=%s[%zu]\\n\", C_TYPE(MEMBER({t}, {n})[0]), \
                     sizeof(MEMBER({t}, {n})) / sizeof(MEMBER({t}, {n})[0]));\n"
                ),
                None => format!("    printf(\"{t}.{n} type=%s\\n\", C_TYPE(MEMBER({t}, {n})));\n"),
            };
        }
    }
    for k in constants {
        let n = &k.c_name;
        c += &match k.value {
            Value::Int(_) => format!("    printf(\"{n}=%llu\\n\", (unsigned long long)({n}));\n"),
            Value::Str(_) => format!("    printf(\"{n}=\\\"%s\\\"\\n\", {n});\n"),
        };
    }
    c + "    return 0;\n}\n"
}

/// The C compiler: `$CC` (may carry arguments), else `cc`.
fn c_compiler() -> Vec<String> {
    let cc = std::env::var("CC").ok().filter(|s| !s.trim().is_empty()).unwrap_or_else(|| "cc".into());
    cc.split_whitespace().map(String::from).collect()
}

/// Compiles `source` against the header with `-Werror`; panics with the compiler's message.
fn compile(compiler: &[String], std_flag: &str, source: &Path, exe: &Path) {
    let include = Path::new(HEADER).parent().expect("include dir");
    let out = Command::new(&compiler[0])
        .args(&compiler[1..])
        .args([std_flag, "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-I"])
        .arg(include)
        .arg(source)
        .arg("-o")
        .arg(exe)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "no C compiler: cannot run `{}` ({e}). This test checks include/plumb_messages.h against the Rust \
                 layouts and needs one: install gcc (apt-get install build-essential) or set CC",
                compiler.join(" ")
            )
        });
    assert!(
        out.status.success(),
        "`{}` failed on the program generated against include/plumb_messages.h ({}); a field or constant the Rust \
         side has is missing or misspelt in the header:\n{}",
        compiler.join(" "),
        source.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn c_facts(program: &str) -> BTreeMap<String, String> {
    let dir = tempfile::tempdir().expect("temp dir");
    let source = dir.path().join("layout.c");
    let exe: PathBuf = dir.path().join("layout");
    std::fs::write(&source, program).expect("writing the C program");
    compile(&c_compiler(), "-std=c11", &source, &exe);
    let out = Command::new(&exe).output().expect("running the compiled C program");
    assert!(out.status.success(), "the C program failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout)
        .expect("utf-8 output")
        .lines()
        .map(|line| {
            let (k, v) = line.split_once('=').expect("key=value line");
            (k.to_string(), v.to_string())
        })
        .collect()
}

/// `#define PLUMB_*` names and `typedef struct Plumb*` names of the header.
fn header_names(prefix: &str) -> Vec<String> {
    let text = std::fs::read_to_string(HEADER).expect("reading include/plumb_messages.h");
    text.lines()
        .filter_map(|l| l.trim_start().strip_prefix(prefix))
        .map(|rest| rest.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).next().unwrap_or("").to_string())
        .collect()
}

/// `pub const NAME` items of `src/*.rs` (inside `impl`s too, so `ALL` is among them).
fn rust_const_names() -> Vec<String> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(SOURCES).expect("reading src/") {
        let path = entry.expect("dir entry").path();
        if path.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&path).expect("reading a source file");
            for line in text.lines() {
                if let Some(rest) = line.trim_start().strip_prefix("pub const ") {
                    names.push(rest.split(':').next().unwrap_or("").trim().to_string());
                }
            }
        }
    }
    names
}

// ---- the tests -----------------------------------------------------------------------------

#[test]
fn header_matches_the_rust_layouts_and_codes() {
    let layouts = layouts();
    let constants = constants();
    let rust = rust_facts(&layouts, &constants);
    let c = c_facts(&c_program(&layouts, &constants));

    let mut diffs = Vec::new();
    for (key, want) in &rust {
        match c.get(key) {
            Some(got) if got == want => {}
            Some(got) => diffs.push(format!("{key}: Rust {want}, C {got}")),
            None => diffs.push(format!("{key}: Rust {want}, not printed by the C program")),
        }
    }
    for key in c.keys().filter(|k| !rust.contains_key(*k)) {
        diffs.push(format!("{key}: printed by the C program, unknown to Rust"));
    }
    assert!(diffs.is_empty(), "include/plumb_messages.h differs from the Rust messages:\n  {}", diffs.join("\n  "));
}

#[test]
fn rust_layouts_have_no_padding() {
    // The fields tile each struct exactly (no implicit padding), so C compilers lay them out
    // the same way without packing pragmas.
    for l in layouts() {
        let mut end = 0;
        for f in &l.fields {
            assert_eq!(f.offset, end, "{}.{}: padding before it", l.c_name, f.name);
            end = f.offset + f.size;
        }
        assert_eq!(end, l.size, "{}: padding at the end", l.c_name);
    }
}

#[test]
fn header_has_no_unchecked_names() {
    let constants = constants();
    let known: Vec<&str> = constants.iter().map(|c| c.c_name.as_str()).chain(HEADER_HELPERS).collect();
    let unchecked: Vec<String> = header_names("#define ").into_iter().filter(|n| !known.contains(&n.as_str())).collect();
    assert!(unchecked.is_empty(), "#defines in the header that the test does not compare with Rust: {unchecked:?}");

    let structs: Vec<String> = layouts().into_iter().map(|l| l.c_name).collect();
    let unchecked: Vec<String> = header_names("typedef struct ").into_iter().filter(|n| !structs.contains(n)).collect();
    assert!(unchecked.is_empty(), "structs in the header that the test does not compare with Rust: {unchecked:?}");
}

#[test]
fn every_rust_constant_is_in_the_header() {
    let covered: Vec<String> = constants().into_iter().map(|c| c.rust_name).collect();
    // `ALL` is each code enum's list, covered code by code.
    let missing: Vec<String> = rust_const_names().into_iter().filter(|n| n != "ALL" && !covered.contains(n)).collect();
    assert!(missing.is_empty(), "pub consts of src/*.rs without a C counterpart in this test and the header: {missing:?}");
}

#[test]
fn header_compiles_as_cpp() {
    // Integrators use the header from C++ too (extern "C", static_assert, alignof).
    let cxx = std::env::var("CXX").ok().filter(|s| !s.trim().is_empty()).unwrap_or_else(|| "c++".into());
    let cxx: Vec<String> = cxx.split_whitespace().map(String::from).collect();
    if Command::new(&cxx[0]).arg("--version").output().is_err() {
        println!("skipped: no C++ compiler (`{}`)", cxx.join(" "));
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let source = dir.path().join("header.cpp");
    std::fs::write(&source, "#include \"plumb_messages.h\"\nint main() { PlumbPoseMsg m{}; return static_cast<int>(m.version); }\n")
        .expect("writing the C++ program");
    compile(&cxx, "-std=c++11", &source, &dir.path().join("header"));
}

#[test]
fn python_client_structs_match_the_rust_layouts() {
    // tools/plumb_pose_client.py mirrors the messages as ctypes structs; `--layout` prints the
    // same facts as the C program (it needs no iceoryx2 wheel, only python3).
    let client = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/plumb_pose_client.py");
    let python = std::env::var("PYTHON").ok().filter(|s| !s.trim().is_empty()).unwrap_or_else(|| "python3".into());
    let out = Command::new(&python)
        .arg(&client)
        .arg("--layout")
        .output()
        .unwrap_or_else(|e| panic!("cannot run `{python}` ({e}): this test checks the ctypes structs of {} against Rust (set PYTHON)", client.display()));
    assert!(out.status.success(), "{} --layout failed: {}", client.display(), String::from_utf8_lossy(&out.stderr));
    let python_facts: BTreeMap<String, String> = String::from_utf8(out.stdout)
        .expect("utf-8 output")
        .lines()
        .map(|line| {
            let (k, v) = line.split_once('=').expect("key=value line");
            (k.to_string(), v.to_string())
        })
        .collect();

    let layouts = layouts();
    let rust = rust_facts(&layouts, &constants());
    let mut diffs = Vec::new();
    for (key, got) in &python_facts {
        match rust.get(key) {
            Some(want) if want == got => {}
            Some(want) => diffs.push(format!("{key}: Rust {want}, Python {got}")),
            None => diffs.push(format!("{key}: printed by the Python client, unknown to Rust")),
        }
    }
    // Every struct and field of Rust is in the Python mirror.
    let struct_keys = rust.keys().filter(|k| layouts.iter().any(|l| k.starts_with(&format!("{} ", l.c_name)) || k.starts_with(&format!("{}.", l.c_name))));
    for key in struct_keys.filter(|k| !python_facts.contains_key(*k)) {
        diffs.push(format!("{key}: Rust {}, missing in the Python client", rust[key]));
    }
    assert!(diffs.is_empty(), "tools/plumb_pose_client.py differs from the Rust messages:\n  {}", diffs.join("\n  "));
}
