//! Option validation: plumb-options' error and range checks, re-exported so the solvers'
//! `validate()` and the config loaders use one definition.

pub use plumb_options::*;
