//! Child processes that cannot outlive their launcher.
//!
//! A stage is spawned by the launcher; if the launcher is SIGKILLed (or crashes) it has
//! no chance to stop its stages, and they would keep publishing into a domain nobody
//! supervises. [`die_with_parent`] makes the kernel send SIGKILL to the child the moment
//! its parent dies (`prctl(PR_SET_PDEATHSIG)`); [`die_with_parent_by`] sends another
//! signal, e.g. SIGTERM to a launcher, which then stops its stages cleanly.
//!
//! [`release_free_heap`] hands the allocator's free pages back to the kernel: a stage's
//! heap is flat over an hour of episodes, but glibc keeps what a larger house freed, and
//! resident memory creeps up in steps (docs/drills.md, "Soak").

use std::os::unix::process::CommandExt;
use std::process::Command;

use nix::sys::prctl;
use nix::sys::signal::Signal;
use nix::unistd::{Pid, getpid, getppid};

/// Arranges for the process `command` spawns to be SIGKILLed when the calling process
/// dies, including when the parent already died before the child could ask for it.
///
/// Linux delivers the parent-death signal when the *thread* that forked the child exits,
/// so spawn from a thread that lives as long as the supervisor (the launcher spawns from
/// its supervision loop, which runs until shutdown).
pub fn die_with_parent(command: &mut Command) {
    die_with_parent_by(command, Signal::SIGKILL);
}

/// [`die_with_parent`] with `signal` instead of SIGKILL. A child that handles the signal
/// (a launcher handles SIGTERM by stopping its graph) gets to clean up; one that does not
/// is ended by it all the same.
pub fn die_with_parent_by(command: &mut Command, signal: Signal) {
    // Taken before the fork: after it, the child compares its parent with this pid.
    let parent: Pid = getpid();
    // SAFETY: the closure runs in the forked child before exec, where only
    // async-signal-safe functions may be called (another thread of the parent may have
    // held the allocator's lock at the fork). It calls exactly two system calls, prctl(2)
    // and getppid(2), both async-signal-safe; it allocates nothing, takes no lock and
    // touches no shared state: `parent` and `signal` are copied integers, and the error values are
    // built from an errno integer or a static kind without allocating
    // (`io::Error::from_raw_os_error`, `io::ErrorKind::into`).
    #[allow(unsafe_code)]
    unsafe {
        command.pre_exec(move || {
            prctl::set_pdeathsig(signal)
                .map_err(|errno| std::io::Error::from_raw_os_error(errno as i32))?;
            // The parent may have died between fork and prctl: then the signal will never
            // come (the child was already re-parented), so refuse to exec at all.
            if getppid() != parent {
                return Err(std::io::ErrorKind::BrokenPipe.into());
            }
            Ok(())
        })
    };
}

/// Returns the C allocator's free memory to the kernel (glibc's `malloc_trim(0)`: the
/// free top of every arena, and every whole free page inside them). True when memory
/// was released. A no-op returning false where the C library is not glibc.
pub fn release_free_heap() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: malloc_trim(3) has no preconditions. It takes each arena's own lock,
        // may be called from any thread at any time outside a signal handler (this is
        // a stage's event loop), and only unmaps or advises away pages of chunks the
        // allocator already holds as free: no live allocation is touched.
        #[allow(unsafe_code)]
        let released = unsafe { libc::malloc_trim(0) };
        released != 0
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;
    use std::time::{Duration, Instant};

    /// The kernel ties the signal to the forking thread: a child spawned from a thread
    /// that then ends is SIGKILLed, which is what happens to a stage when its launcher
    /// dies. (Killing this test process itself would end the test.)
    #[test]
    fn child_is_killed_when_the_spawning_thread_ends() {
        let spawner = std::thread::spawn(|| {
            let mut command = Command::new("sleep");
            command.arg("30");
            die_with_parent(&mut command);
            command.spawn()
        });
        let mut child = spawner
            .join()
            .expect("spawning thread")
            .expect("spawn sleep");
        let started = Instant::now();
        loop {
            if let Some(status) = child.try_wait().expect("wait for sleep") {
                assert_eq!(status.signal(), Some(Signal::SIGKILL as i32), "{status:?}");
                break;
            }
            if started.elapsed() > Duration::from_secs(2) {
                let _ = child.kill();
                panic!("child still alive 2 s after the spawning thread ended");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn child_runs_normally_while_the_parent_lives() {
        let mut command = Command::new("true");
        die_with_parent(&mut command);
        let status = command.status().expect("run true");
        assert!(status.success(), "{status:?}");
    }

    /// This process's private resident memory (RssAnon), KiB.
    fn anon_kib() -> u64 {
        let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
        status
            .lines()
            .find_map(|l| l.strip_prefix("RssAnon:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .expect("RssAnon in /proc/self/status")
    }

    /// Free chunks below a live one stay resident until trimmed: 64 MiB in 16 KiB blocks
    /// (below glibc's mmap threshold), every 16th kept, is about 60 MiB free in the heap
    /// that `free` alone does not return.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn free_heap_pages_are_returned() {
        let mut blocks: Vec<Vec<u8>> = (0..4096).map(|i| vec![(i % 251) as u8; 16 << 10]).collect();
        let kept: Vec<Vec<u8>> = blocks
            .drain(..)
            .enumerate()
            .filter_map(|(i, b)| (i % 16 == 15).then_some(b))
            .collect();
        let before = anon_kib();
        assert!(release_free_heap(), "nothing was released");
        let after = anon_kib();
        assert!(
            before >= after + 32 * 1024,
            "RssAnon {before} KiB before the trim, {after} KiB after: expected ≥ 32 MiB less"
        );
        // The kept blocks hold the freed ones below the top of the heap.
        drop(std::hint::black_box(kept));
    }
}
