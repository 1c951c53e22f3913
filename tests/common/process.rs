//! A child process's output read line by line on a thread, so a test can
//! wait for a line with a deadline instead of blocking on the pipe.

use std::io::{BufRead, BufReader, Read};
use std::sync::mpsc;
use std::time::Instant;

/// One line of a child's output and when it arrived.
pub struct Line {
    /// When the reading thread got it.
    pub at: Instant,
    /// The line, without its newline.
    pub text: String,
}

/// Reads `pipe` (a child's stdout or stderr) on its own thread until it
/// closes or the receiver is dropped.
pub fn lines_of(pipe: impl Read + Send + 'static) -> mpsc::Receiver<Line> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for text in BufReader::new(pipe).lines().map_while(Result::ok) {
            if tx.send(Line { at: Instant::now(), text }).is_err() {
                break;
            }
        }
    });
    rx
}
