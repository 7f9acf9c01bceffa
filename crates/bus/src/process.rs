//! Child processes that cannot outlive their launcher.
//!
//! A stage is spawned by the launcher; if the launcher is SIGKILLed (or crashes) it has
//! no chance to stop its stages, and they would keep publishing into a domain nobody
//! supervises. [`die_with_parent`] makes the kernel send SIGKILL to the child the moment
//! its parent dies (`prctl(PR_SET_PDEATHSIG)`); [`die_with_parent_by`] sends another
//! signal, e.g. SIGTERM to a launcher, which then stops its stages cleanly.
//!
//! The C allocator's heap of a stage, one of two ways (docs/drills.md, "Soak"):
//! [`release_free_heap`] hands the allocator's free pages back to the kernel (a stage's
//! heap is flat over an hour of episodes, but glibc keeps what a larger house freed, and
//! resident memory creeps up in steps), or [`reserve_heap`] prefaults a fixed heap at
//! start and keeps it (the ROS 2 real-time recipe: resident memory is the reservation,
//! whatever the house). [`heap_stats`] says what the heap holds and what is in use.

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

/// What the C allocator holds ([`heap_stats`]), over every arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeapStats {
    /// Bytes in live allocations (glibc's `uordblks + hblkhd`).
    pub in_use_bytes: u64,
    /// Bytes the heap holds from the kernel, in use or free (`arena + hblkhd`).
    pub held_bytes: u64,
}

/// The C allocator's [`HeapStats`] (glibc's `mallinfo2`); `None` where the C library is
/// not glibc.
pub fn heap_stats() -> Option<HeapStats> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallinfo2(3) has no preconditions: it takes each arena's lock, walks
        // the allocator's own bookkeeping and returns a plain struct by value.
        #[allow(unsafe_code)]
        let info = unsafe { libc::mallinfo2() };
        Some(HeapStats {
            in_use_bytes: (info.uordblks + info.hblkhd) as u64,
            held_bytes: (info.arena + info.hblkhd) as u64,
        })
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}

/// The largest heap reservation a stage may ask for, in MiB (16 GiB): the graph file's
/// `heap_reserve_mib` and the stage runtime's `CGFM_HEAP_RESERVE_MIB` both stop here.
pub const MAX_HEAP_RESERVE_MIB: u64 = 16 * 1024;

/// Why [`reserve_heap`] could not reserve.
#[derive(Debug, thiserror::Error)]
pub enum HeapReserveError {
    #[error("a heap reservation needs glibc's allocator (this C library is not glibc)")]
    Unsupported,
    #[error("glibc refused mallopt({option}, {value})")]
    Refused { option: &'static str, value: i32 },
}

/// Makes the C allocator's heap hold at least `bytes`, every page of it resident, and
/// keep it: one arena for every thread, no block in its own mapping, the heap's top never
/// given back (glibc's `M_ARENA_MAX` 1, `M_MMAP_MAX` 0, `M_TRIM_THRESHOLD` −1, as the ROS 2
/// real-time guide prefaults a node's heap). Resident memory then stays at the
/// reservation while the working set fits in it, and grows past it only if the heap
/// does, which [`heap_stats`] shows. Call it first thing in `main`, before other threads
/// start and before a large allocation, and never call [`release_free_heap`] after it.
pub fn reserve_heap(bytes: u64) -> Result<HeapStats, HeapReserveError> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        for (option, name, value) in [
            (libc::M_ARENA_MAX, "M_ARENA_MAX", 1),
            (libc::M_MMAP_MAX, "M_MMAP_MAX", 0),
            (libc::M_TRIM_THRESHOLD, "M_TRIM_THRESHOLD", -1),
        ] {
            // SAFETY: mallopt(3) only sets one of the allocator's tunables under its own
            // lock; the three set here change where future blocks come from and when the
            // heap shrinks, never a live allocation.
            #[allow(unsafe_code)]
            let done = unsafe { libc::mallopt(option, value) };
            if done != 1 {
                return Err(HeapReserveError::Refused {
                    option: name,
                    value,
                });
            }
        }
        // One block as large as the reservation less what is in use: wherever it lands,
        // the heap then holds at least `bytes`.
        let in_use = heap_stats().map_or(0, |s| s.in_use_bytes);
        let grow = usize::try_from(bytes.saturating_sub(in_use)).unwrap_or(usize::MAX);
        if grow > 0 {
            // A non-zero fill writes every page (a zero fill may skip the fresh pages the
            // kernel gave zeroed); freed, the block joins the heap's top, which stays.
            let block = vec![0xA5u8; grow];
            drop(std::hint::black_box(block));
        }
        heap_stats().ok_or(HeapReserveError::Unsupported)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        let _ = bytes;
        Err(HeapReserveError::Unsupported)
    }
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

    /// Runs `test` (an ignored test of this module) alone in a child process: the
    /// allocator's tunables are the process's, and other tests trim its heap.
    fn in_child_process(test: &str) {
        let exe = std::env::current_exe().expect("test binary");
        let output = Command::new(exe)
            .args([
                "--exact",
                test,
                "--ignored",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env("CGFM_HEAP_TEST_CHILD", "1")
            .output()
            .expect("running the test binary");
        let text = String::from_utf8_lossy(&output.stdout).into_owned()
            + &String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{test} failed:\n{text}");
        assert!(text.contains("1 passed"), "{test} did not run:\n{text}");
    }

    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn a_reserved_heap_is_resident_and_stays_put() {
        in_child_process("process::tests::reserved_heap_child");
    }

    /// 64 MiB reserved: RssAnon rises by about that at once; a working set that fits (32
    /// MiB of 64 KiB blocks, allocated and freed five times, and one 24 MiB block) neither
    /// grows the heap nor moves RssAnon; the heap is not given back.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    #[ignore = "run by a_reserved_heap_is_resident_and_stays_put in its own process"]
    fn reserved_heap_child() {
        if std::env::var_os("CGFM_HEAP_TEST_CHILD").is_none() {
            return;
        }
        const MIB: u64 = 1 << 20;
        let before = anon_kib();
        let reserved = reserve_heap(64 * MIB).expect("reserve");
        assert!(reserved.held_bytes >= 64 * MIB, "{reserved:?}");
        let after = anon_kib();
        assert!(
            after >= before + 60 * 1024,
            "RssAnon {before} → {after} KiB"
        );
        for round in 0..5u8 {
            let blocks: Vec<Vec<u8>> = (0..512).map(|_| vec![round | 1; 64 << 10]).collect();
            drop(std::hint::black_box(blocks));
            drop(std::hint::black_box(vec![round | 1; 24 << 20]));
        }
        let stats = heap_stats().expect("stats");
        assert!(
            stats.held_bytes <= reserved.held_bytes + 2 * MIB,
            "the heap grew from {reserved:?} to {stats:?}"
        );
        let end = anon_kib();
        assert!(
            end.abs_diff(after) <= 2 * 1024,
            "RssAnon moved from {after} to {end} KiB inside the reservation"
        );
        assert!(stats.in_use_bytes < 8 * MIB, "{stats:?}");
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
