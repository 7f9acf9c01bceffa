//! The event loop every stage runs: a WaitSet over the wake-up listeners of its inputs
//! plus periodic timers. Blocks in the kernel between events; no polling.

use std::ops::ControlFlow;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use iceoryx2::service::ipc;
use iceoryx2::waitset::WaitSetRunResult;

use crate::BusError;

/// Something that can wake the event loop: every subscriber.
pub trait Wakeable {
    #[doc(hidden)]
    fn wakeup_listener(&self) -> &Listener<ipc::Service>;
}

/// Why the loop called back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// Input `i` (index into the `inputs` slice) may have new data.
    Input(usize),
    /// Timer `i` (index into the `timers` slice) elapsed.
    Timer(usize),
}

/// Why the loop returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopExit {
    /// SIGTERM or SIGINT arrived.
    TerminationRequested,
    /// The callback returned `ControlFlow::Break`.
    Stopped,
}

/// Runs until a termination signal or until `on_wake` breaks. Every input is offered
/// once at the start (data may already be waiting); then `on_wake` is called for each
/// input whose publisher notified and each timer that elapsed. Wake-ups of one input
/// coalesce: the callback must take everything pending on that input.
pub fn event_loop(
    inputs: &[&dyn Wakeable],
    timers: &[Duration],
    mut on_wake: impl FnMut(Wake) -> ControlFlow<()>,
) -> Result<LoopExit, BusError> {
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| BusError::iceoryx("waitset creation", "event loop", e))?;
    let mut input_guards = Vec::with_capacity(inputs.len());
    for input in inputs {
        input_guards.push(
            waitset
                .attach_notification(input.wakeup_listener())
                .map_err(|e| BusError::iceoryx("waitset attach", "event loop", e))?,
        );
    }
    let mut timer_guards = Vec::with_capacity(timers.len());
    for period in timers {
        timer_guards.push(
            waitset
                .attach_interval(*period)
                .map_err(|e| BusError::iceoryx("waitset attach", "event loop", e))?,
        );
    }

    for index in 0..inputs.len() {
        if on_wake(Wake::Input(index)).is_break() {
            return Ok(LoopExit::Stopped);
        }
    }

    let mut stopped = false;
    let mut process = |attachment: iceoryx2::waitset::WaitSetAttachmentId<ipc::Service>| {
        for (index, guard) in input_guards.iter().enumerate() {
            if attachment.has_event_from(guard) {
                // Consume the notifications so the listener's descriptor is quiet again.
                let _ = inputs[index].wakeup_listener().try_wait(|_| {});
                if on_wake(Wake::Input(index)).is_break() {
                    stopped = true;
                    return CallbackProgression::Stop;
                }
            }
        }
        for (index, guard) in timer_guards.iter().enumerate() {
            if attachment.has_event_from(guard) && on_wake(Wake::Timer(index)).is_break() {
                stopped = true;
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    };
    let result = loop {
        match waitset.wait_and_process(&mut process) {
            // The wait returned early because *some* signal arrived (EINTR): SIGCONT after
            // a SIGSTOP, SIGCHLD, SIGWINCH… Waiting again is right for all of them; when it
            // was SIGINT or SIGTERM, iceoryx2's handler recorded it and the next wait
            // returns `TerminationRequest` before blocking.
            Ok(WaitSetRunResult::Interrupt) => continue,
            other => break other,
        }
    };
    match result {
        Ok(WaitSetRunResult::TerminationRequest) => Ok(LoopExit::TerminationRequested),
        Ok(WaitSetRunResult::StopRequest) if stopped => Ok(LoopExit::Stopped),
        Ok(other) => Err(BusError::iceoryx(
            "waitset run",
            "event loop",
            format!("unexpected end {other:?}"),
        )),
        Err(e) => Err(BusError::iceoryx("waitset run", "event loop", e)),
    }
}
