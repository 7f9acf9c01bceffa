//! An in-memory [`Outbox`] for the stages' unit tests: records every message.

use cgfm_stage::{Outbox, StageError};
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::sensor::RgbdFrame;
use cgfm_wire::{Channel, Message};

#[derive(Default)]
pub struct Recorder {
    pub messages: Vec<(Channel, Vec<u8>)>,
}

impl Outbox for Recorder {
    fn frame(&mut self, _write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
        Ok(())
    }
    fn grid(&mut self, _write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
        Ok(())
    }
    fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
        self.messages.push((channel, bytes.to_vec()));
        Ok(())
    }
}

impl Recorder {
    /// Every message of type `M` published so far, in order.
    pub fn decoded<M: Message>(&self) -> Vec<M> {
        self.messages
            .iter()
            .filter(|(c, _)| *c == M::CHANNEL)
            .filter_map(|(_, b)| cgfm_wire::decode::<M>(b).ok())
            .collect()
    }
}
