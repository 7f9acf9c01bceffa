//! The last lines a child process wrote to stderr, kept while they are passed on.
//!
//! When a stage gives up, the reason is usually in its own log ("no models directory
//! found … run scripts/setup.sh"), not in its exit status. The launcher pipes every
//! stage's stderr through a [`LineTail`], which forwards each line unchanged to the
//! launcher's stderr and remembers the last few, so the launcher's error can quote them.
//! `cgfm demo`, `drill` and `soak` do the same with their launcher's stderr.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Longest line kept, in characters; a longer one is cut (forwarding is unchanged).
const MAX_LINE_CHARS: usize = 400;

/// The last `capacity` lines of a stream, shared between its reader thread and whoever
/// reports them. Clones share the same lines.
#[derive(Clone, Debug)]
pub struct LineTail {
    lines: Arc<Mutex<VecDeque<String>>>,
    capacity: usize,
}

impl LineTail {
    pub fn new(capacity: usize) -> Self {
        Self {
            lines: Arc::new(Mutex::new(VecDeque::with_capacity(capacity))),
            capacity,
        }
    }

    /// Reads `source` line by line on a new thread until it ends, writing each line to
    /// `sink` as it came and keeping it (without colour codes or the newline). The thread
    /// ends with the stream, i.e. when every writer (the process and its children) closed it.
    pub fn follow(
        &self,
        name: &str,
        source: impl Read + Send + 'static,
        mut sink: impl Write + Send + 'static,
    ) -> std::io::Result<JoinHandle<()>> {
        let tail = self.clone();
        std::thread::Builder::new()
            .name(format!("stderr-{name}"))
            .spawn(move || {
                let mut reader = BufReader::new(source);
                let mut line = Vec::new();
                loop {
                    line.clear();
                    match reader.read_until(b'\n', &mut line) {
                        Ok(0) | Err(_) => return,
                        Ok(_) => {}
                    }
                    // Whoever reads our stderr may be gone; the line is still kept.
                    let _ = sink.write_all(&line);
                    tail.push(&String::from_utf8_lossy(&line));
                }
            })
    }

    /// Keeps `line` (colour codes and surrounding whitespace removed; empty lines skipped).
    pub fn push(&self, line: &str) {
        let clean = strip_ansi(line);
        let clean = clean.trim();
        if clean.is_empty() || self.capacity == 0 {
            return;
        }
        let kept: String = clean.chars().take(MAX_LINE_CHARS).collect();
        let mut lines = self.lines.lock().unwrap_or_else(PoisonError::into_inner);
        while lines.len() >= self.capacity {
            lines.pop_front();
        }
        lines.push_back(kept);
    }

    /// The kept lines, oldest first.
    pub fn lines(&self) -> Vec<String> {
        let lines = self.lines.lock().unwrap_or_else(PoisonError::into_inner);
        lines.iter().cloned().collect()
    }
}

/// Waits at most `limit` for a [`LineTail::follow`] thread to reach the end of its
/// stream, so that the lines a process wrote just before it exited are kept before they
/// are reported. A stream still held open (a grandchild inherited it) is not waited for.
pub fn settle(reader: Option<JoinHandle<()>>, limit: Duration) {
    let Some(reader) = reader else {
        return;
    };
    let started = Instant::now();
    while !reader.is_finished() && started.elapsed() < limit {
        std::thread::sleep(Duration::from_millis(5));
    }
    if reader.is_finished() {
        let _ = reader.join();
    }
}

/// `text` without ANSI escape sequences (`ESC [ … letter`), as tracing's coloured output
/// writes them.
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if c != '\u{1b}' {
            out.push(c);
            continue;
        }
        if chars.peek() == Some(&'[') {
            chars.next();
            // Parameters and intermediates up to the final byte (@ to ~).
            for c in chars.by_ref() {
                if ('@'..='~').contains(&c) {
                    break;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_last_lines_without_colour_codes() {
        let tail = LineTail::new(2);
        tail.push("first\n");
        tail.push("\u{1b}[31mERROR\u{1b}[0m mapping: no models directory found\n");
        tail.push("   \n");
        tail.push("third");
        assert_eq!(
            tail.lines(),
            vec![
                "ERROR mapping: no models directory found".to_owned(),
                "third".to_owned()
            ]
        );
    }

    #[test]
    fn follows_a_stream_forwarding_every_line() {
        let tail = LineTail::new(10);
        let forwarded = Arc::new(Mutex::new(Vec::new()));
        struct Shared(Arc<Mutex<Vec<u8>>>);
        impl Write for Shared {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(buf);
                Ok(buf.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let text = "one\ntwo\nno newline at the end";
        let reader = tail
            .follow("test", text.as_bytes(), Shared(forwarded.clone()))
            .unwrap();
        settle(Some(reader), Duration::from_secs(5));
        assert_eq!(tail.lines(), vec!["one", "two", "no newline at the end"]);
        assert_eq!(forwarded.lock().unwrap().as_slice(), text.as_bytes());
    }

    #[test]
    fn a_long_line_is_cut() {
        let tail = LineTail::new(1);
        tail.push(&"x".repeat(10_000));
        assert_eq!(tail.lines()[0].chars().count(), MAX_LINE_CHARS);
    }
}
