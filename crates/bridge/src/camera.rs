//! Colour and depth images from ROS 2, paired into cgfm RGB-D frames by stamp. Pure:
//! images in, pairs and counts out.
//!
//! A ROS 2 camera publishes colour and depth on two topics, each with its own stamp; a
//! cgfm frame holds both. An image waits (at most [`WAITING_PER_STREAM`] per stream)
//! for the image of the other stream whose stamp is nearest to its own and within the
//! tolerance. Each stream is assumed to arrive in stamp order, so once an image of the
//! other stream is newer than `stamp + tolerance`, a waiting image can never be paired:
//! it is dropped and counted, as are images pushed out of a full queue.

use std::collections::VecDeque;

/// How many images of one stream wait for their partner.
pub const WAITING_PER_STREAM: usize = 4;

/// One decoded camera image.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraImage<P> {
    pub stamp_ns: u64,
    pub width: u32,
    pub height: u32,
    pub pixels: P,
}

/// A colour image (RGB, 3 bytes a pixel) and a depth image (metres) of one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdPair {
    pub colour: CameraImage<Vec<u8>>,
    pub depth: CameraImage<Vec<f32>>,
}

/// Pairs colour and depth images by stamp.
#[derive(Debug)]
pub struct StampPairer {
    tolerance_ns: u64,
    colour: VecDeque<CameraImage<Vec<u8>>>,
    depth: VecDeque<CameraImage<Vec<f32>>>,
    unpaired: u64,
}

/// The index of the waiting image nearest to `stamp_ns` within `tolerance_ns` (and of
/// the same size), if any.
fn nearest<P>(
    waiting: &VecDeque<CameraImage<P>>,
    stamp_ns: u64,
    size: (u32, u32),
    tolerance_ns: u64,
) -> Option<usize> {
    waiting
        .iter()
        .enumerate()
        .filter(|(_, image)| (image.width, image.height) == size)
        .map(|(index, image)| (index, image.stamp_ns.abs_diff(stamp_ns)))
        .filter(|(_, distance)| *distance <= tolerance_ns)
        .min_by_key(|(_, distance)| *distance)
        .map(|(index, _)| index)
}

/// Drops (and counts) the waiting images that can no longer be paired: older than
/// `newest_other_ns - tolerance_ns`, or beyond the queue length.
fn prune<P>(
    waiting: &mut VecDeque<CameraImage<P>>,
    newest_other_ns: u64,
    tolerance_ns: u64,
) -> u64 {
    let before = waiting.len();
    waiting.retain(|image| image.stamp_ns.saturating_add(tolerance_ns) >= newest_other_ns);
    let mut dropped = (before - waiting.len()) as u64;
    while waiting.len() > WAITING_PER_STREAM {
        waiting.pop_front();
        dropped += 1;
    }
    dropped
}

/// Pairs `image` with its nearest partner in `others`, or queues it in `own`. Images of
/// either stream older than the pair are dropped and counted: their partner will not come.
fn pair_one<A, B>(
    image: CameraImage<A>,
    own: &mut VecDeque<CameraImage<A>>,
    others: &mut VecDeque<CameraImage<B>>,
    tolerance_ns: u64,
    unpaired: &mut u64,
) -> Option<(CameraImage<A>, CameraImage<B>)> {
    let size = (image.width, image.height);
    match nearest(others, image.stamp_ns, size, tolerance_ns) {
        Some(index) => {
            let partner = others.remove(index)?;
            let older_others = others
                .iter()
                .take_while(|o| o.stamp_ns < partner.stamp_ns)
                .count();
            others.drain(..older_others);
            let older_own = own
                .iter()
                .take_while(|o| o.stamp_ns < image.stamp_ns)
                .count();
            own.drain(..older_own);
            *unpaired += (older_others + older_own) as u64;
            Some((image, partner))
        }
        None => {
            *unpaired += prune(others, image.stamp_ns, tolerance_ns);
            own.push_back(image);
            *unpaired += prune(own, 0, tolerance_ns);
            None
        }
    }
}

impl StampPairer {
    pub fn new(tolerance_ns: u64) -> Self {
        Self {
            tolerance_ns,
            colour: VecDeque::new(),
            depth: VecDeque::new(),
            unpaired: 0,
        }
    }

    /// A colour image arrived: the pair it completes, if any.
    pub fn colour(&mut self, image: CameraImage<Vec<u8>>) -> Option<RgbdPair> {
        pair_one(
            image,
            &mut self.colour,
            &mut self.depth,
            self.tolerance_ns,
            &mut self.unpaired,
        )
        .map(|(colour, depth)| RgbdPair { colour, depth })
    }

    /// A depth image arrived: the pair it completes, if any.
    pub fn depth(&mut self, image: CameraImage<Vec<f32>>) -> Option<RgbdPair> {
        pair_one(
            image,
            &mut self.depth,
            &mut self.colour,
            self.tolerance_ns,
            &mut self.unpaired,
        )
        .map(|(depth, colour)| RgbdPair { colour, depth })
    }

    /// Images dropped without a partner so far.
    pub fn unpaired(&self) -> u64 {
        self.unpaired
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn colour(stamp_ns: u64) -> CameraImage<Vec<u8>> {
        CameraImage {
            stamp_ns,
            width: 2,
            height: 1,
            pixels: vec![stamp_ns as u8; 6],
        }
    }

    fn depth(stamp_ns: u64) -> CameraImage<Vec<f32>> {
        CameraImage {
            stamp_ns,
            width: 2,
            height: 1,
            pixels: vec![stamp_ns as f32; 2],
        }
    }

    #[test]
    fn images_within_the_tolerance_pair_in_either_order() {
        let mut pairer = StampPairer::new(10 * MS);
        assert_eq!(pairer.colour(colour(100 * MS)), None);
        let pair = pairer.depth(depth(105 * MS)).unwrap();
        assert_eq!(pair.colour.stamp_ns, 100 * MS);
        assert_eq!(pair.depth.stamp_ns, 105 * MS);
        assert_eq!(pairer.depth(depth(133 * MS)), None);
        let pair = pairer.colour(colour(133 * MS)).unwrap();
        assert_eq!(pair.depth.pixels, vec![(133 * MS) as f32; 2]);
        assert_eq!(pairer.unpaired(), 0);
    }

    #[test]
    fn the_nearest_stamp_wins_and_the_older_images_are_counted_unpaired() {
        let mut pairer = StampPairer::new(20 * MS);
        assert_eq!(pairer.depth(depth(90 * MS)), None);
        assert_eq!(pairer.depth(depth(98 * MS)), None);
        assert_eq!(pairer.depth(depth(115 * MS)), None);
        let pair = pairer.colour(colour(100 * MS)).unwrap();
        assert_eq!(pair.depth.stamp_ns, 98 * MS);
        // 90 ms is older than the pair: its colour partner will not come.
        assert_eq!(pairer.unpaired(), 1);
        // 115 ms still waits and pairs with the next colour image.
        assert_eq!(
            pairer.colour(colour(118 * MS)).unwrap().depth.stamp_ns,
            115 * MS
        );
    }

    #[test]
    fn images_outside_the_tolerance_are_dropped_and_counted() {
        let mut pairer = StampPairer::new(5 * MS);
        assert_eq!(pairer.colour(colour(100 * MS)), None);
        // Depth 50 ms later: colour 100 can never pair (streams arrive in order).
        assert_eq!(pairer.depth(depth(150 * MS)), None);
        assert_eq!(pairer.unpaired(), 1);
        // A depth stream that stops: colour images queue, the oldest pushed out.
        let mut pairer = StampPairer::new(5 * MS);
        for i in 0..(WAITING_PER_STREAM as u64 + 3) {
            assert_eq!(pairer.colour(colour(i * 100 * MS)), None);
        }
        assert_eq!(pairer.unpaired(), 3);
    }

    #[test]
    fn images_of_different_sizes_never_pair() {
        let mut pairer = StampPairer::new(5 * MS);
        let mut small = depth(100 * MS);
        small.width = 1;
        small.pixels.truncate(1);
        assert_eq!(pairer.depth(small), None);
        assert_eq!(pairer.colour(colour(100 * MS)), None);
    }
}
