//! Standard output of plumb's command-line tools. `println!` panics when the reader has gone
//! (`plumb-build inspect X | head`); [`write`] returns [`StdoutError::Closed`] instead, and the
//! tools' `main` then ends quietly with [`CLOSED_STATUS`], the status of a process stopped by
//! SIGPIPE, as coreutils do.

use std::io::Write;

/// Exit status after standard output was closed: 128 + SIGPIPE.
pub const CLOSED_STATUS: u8 = 141;

#[derive(Debug, thiserror::Error)]
pub enum StdoutError {
    /// The reader of standard output has gone (a closed pipe).
    #[error("standard output closed")]
    Closed,
    #[error("writing to standard output: {0}")]
    Failed(std::io::Error),
}

/// Writes (and flushes) to standard output.
pub fn write(args: std::fmt::Arguments) -> Result<(), StdoutError> {
    let mut stdout = std::io::stdout().lock();
    stdout.write_fmt(args).and_then(|()| stdout.flush()).map_err(|e| match e.kind() {
        std::io::ErrorKind::BrokenPipe => StdoutError::Closed,
        _ => StdoutError::Failed(e),
    })
}

/// Whether `e` (a tool's failure) is a closed standard output.
pub fn is_closed(e: &(dyn std::error::Error + 'static)) -> bool {
    matches!(e.downcast_ref::<StdoutError>(), Some(StdoutError::Closed))
}
