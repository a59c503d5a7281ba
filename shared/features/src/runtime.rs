//! ONNX Runtime start-up: the provisioned library is loaded once per process (ort's
//! `load-dynamic`), then sessions are created from model files with explicit thread counts.

use std::path::Path;
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;

use crate::error::{FeaturesError, OptionError, Result, ort_err};
use crate::locate;

/// The process's one ONNX Runtime environment (ort allows one), or why it failed.
static ENV: OnceLock<std::result::Result<Environment, String>> = OnceLock::new();

/// Environment variable that lets ONNX Runtime's own log lines through to stderr, at and above
/// the level it names (`verbose`, `info`, `warning`, `error`, `fatal`). Unset (the default),
/// ONNX Runtime logs nothing: its errors reach the user once, inside plumb's one-line error.
pub const LOG_ENV: &str = "PLUMB_ORT_LOG";

/// The ONNX Runtime log level [`LOG_ENV`] asks for; `None` = silent.
fn ort_log_level() -> Option<ort::logging::LogLevel> {
    use ort::logging::LogLevel;
    match std::env::var(LOG_ENV).ok()?.to_ascii_lowercase().as_str() {
        "verbose" | "trace" | "debug" => Some(LogLevel::Verbose),
        "info" => Some(LogLevel::Info),
        "warning" | "warn" => Some(LogLevel::Warning),
        "error" => Some(LogLevel::Error),
        "fatal" => Some(LogLevel::Fatal),
        _ => None,
    }
}

/// Loads ONNX Runtime from the plumb cache and creates the environment (idempotent; later
/// calls return the first outcome). ONNX Runtime's log goes through plumb's logger: nothing by
/// default, plain `onnxruntime: <level>: <message>` lines on stderr with [`LOG_ENV`] set.
pub fn init() -> Result<&'static Environment> {
    let lib = locate::ort_library()?;
    let outcome = ENV.get_or_init(|| {
        let builder = ort::init_from(&lib).map_err(|e| e.to_string())?;
        let threshold = ort_log_level();
        let logger: ort::logging::LoggerFunction = std::sync::Arc::new(move |level, _category, _id, _location, message| {
            if threshold.is_some_and(|t| level >= t) {
                eprintln!("onnxruntime: {level:?}: {message}");
            }
        });
        let env = builder.with_name("plumb").with_logger(logger).build().map_err(|e| e.to_string())?;
        // The logger filters too, but ONNX Runtime should not even format what nobody reads.
        env.set_log_level(threshold.unwrap_or(ort::logging::LogLevel::Fatal));
        Ok(env)
    });
    outcome.as_ref().map_err(|reason| FeaturesError::LibraryLoad { path: lib, reason: reason.clone() })
}

/// Session settings shared by every model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionOptions {
    /// Intra-op threads (the robot gives each model a fixed count; 2 on the CI machines).
    pub intra_threads: usize,
    /// Let idle intra-op threads spin-wait for work: lower latency on cores reserved for the
    /// model, wasted CPU where cores are shared (the default, off).
    pub spin_wait: bool,
    /// Treat subnormal floats as zero (DAZ/FTZ on ONNX Runtime's threads). Attention softmax
    /// weights underflow into subnormals, which the CPU handles on a slow path: with them
    /// flushed LightGlue runs 25 % faster at 512 + 512 points and 2x at 1024 + 1024 (all
    /// layers, 2 threads; shared/features/README.md). Values below 1.2e-38 become zero; the
    /// features and matches stay those of the reference.
    pub flush_denormals: bool,
    /// Run SELU with plumb's vectorised kernel ([`crate::selu`]) instead of ONNX Runtime's,
    /// which evaluates `exp` one value at a time: ALIKED runs 3-10 % faster, features within
    /// float rounding of ONNX Runtime's (shared/features/README.md "SELU").
    pub plumb_selu: bool,
    /// ONNX Runtime's CPU arena: it keeps the largest activations of every run reserved for the
    /// next, so a session's memory is its worst frame's, held for good. Off, each run takes its
    /// tensors from the system allocator and gives them back.
    pub memory_arena: bool,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self { intra_threads: 2, spin_wait: false, flush_denormals: true, plumb_selu: true, memory_arena: true }
    }
}

/// Most intra-op threads a session may ask for. Far more threads than cores do not help, and
/// hundreds of them (spin-waiting or not) stall ONNX Runtime's thread pool.
pub const MAX_INTRA_THREADS: usize = 64;

impl SessionOptions {
    /// Every value within what it can mean; session creation refuses options this refuses.
    pub fn validate(&self) -> std::result::Result<(), OptionError> {
        if !(1..=MAX_INTRA_THREADS).contains(&self.intra_threads) {
            return Err(OptionError {
                key: "intra_threads".into(),
                value: self.intra_threads.to_string(),
                allowed: format!("must be 1..={MAX_INTRA_THREADS}"),
            });
        }
        Ok(())
    }
}

fn builder(env: &Environment, what: &str, opts: SessionOptions) -> Result<ort::session::builder::SessionBuilder> {
    opts.validate()?;
    let builder = Session::builder(env)
        .map_err(ort_err(what))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(ort_err(what))?
        .with_intra_threads(opts.intra_threads.max(1))
        .map_err(ort_err(what))?
        .with_inter_threads(1)
        .map_err(ort_err(what))?
        .with_intra_op_spinning(opts.spin_wait)
        .map_err(ort_err(what))?
        .with_execution_providers([ort::ep::CPU::default().with_arena_allocator(opts.memory_arena).build()])
        .map_err(ort_err(what))?;
    let builder = if opts.plumb_selu { builder.with_operators(crate::selu::operators().map_err(ort_err(what))?).map_err(ort_err(what))? } else { builder };
    if opts.flush_denormals { builder.with_flush_to_zero().map_err(ort_err(what)) } else { Ok(builder) }
}

/// Opens `path` as an ONNX Runtime session (CPU provider, all graph optimisations).
pub fn session(path: &Path, opts: SessionOptions) -> Result<Session> {
    let env = init()?;
    if !path.is_file() {
        return Err(FeaturesError::ModelMissing(path.to_path_buf()));
    }
    let what = format!("loading {}", path.display());
    builder(env, &what, opts)?.commit_from_file(path).map_err(ort_err(what))
}

/// Opens an ONNX graph held in memory (`name` is for error messages).
pub fn session_from_memory(name: &str, bytes: &[u8], opts: SessionOptions) -> Result<Session> {
    let env = init()?;
    let what = format!("loading {name} from memory");
    builder(env, &what, opts)?.commit_from_memory(bytes).map_err(ort_err(what))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subnormals_are_flushed_unless_a_config_says_otherwise() {
        assert!(SessionOptions::default().flush_denormals);
        let kept: SessionOptions = serde_json::from_str(r#"{"flush_denormals": false}"#).unwrap();
        assert_eq!(kept, SessionOptions { flush_denormals: false, ..SessionOptions::default() });
        assert!(serde_json::from_str::<SessionOptions>(r#"{"flush_denormal": false}"#).is_err(), "a misspelt key is refused");
    }
}
