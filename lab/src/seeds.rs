//! Every block of seeds the lab uses, in one place, so that a figure can say which it came
//! from and the blocks never overlap. A seed draws everything random in a run: the
//! scripted operator's timing, amplitudes and pushes, the simulator's sensor noise and
//! bias, and (in the learning) the object's placement.
//!
//! - [`DEVELOPMENT`]: the section III-B experiments' defaults were developed and tuned on
//!   these; figures from them are development figures.
//! - [`HELD_OUT`]: nothing was tuned on these; the README's headline figures of `lab
//!   suite` come from here (the default of `lab experiment` and `lab suite`).
//! - The learning's blocks: [`DEMONSTRATIONS`] (collection), [`TRAINING`] (the split and
//!   the training), [`LEARNING_DEVELOPMENT`] (where its design was chosen) and
//!   [`LEARNING_HELD_OUT`] (its headline runs).
//! - [`FAMILY`]: the generated objects of `lab family` (each drawn from one of these; the
//!   trials on them use [`HELD_OUT`]).

use std::ops::Range;

/// Section III-B's development seeds (trial k of a run uses the first + k).
pub const DEVELOPMENT: Range<u64> = 1..11;
/// Section III-B's held-out seeds.
pub const HELD_OUT: Range<u64> = 1001..1011;
/// The learning's demonstrations, tried in order until enough succeed.
pub const DEMONSTRATIONS: Range<u64> = 2001..2101;
/// The learning's split and training seed.
pub const TRAINING: u64 = 1;
/// The learning's headline evaluation runs.
pub const LEARNING_HELD_OUT: Range<u64> = 3001..3101;
/// The learning's development evaluation runs.
pub const LEARNING_DEVELOPMENT: Range<u64> = 4001..4101;
/// The object family's draws (`lab family --family-seed`; its trials run on [`HELD_OUT`]).
pub const FAMILY: Range<u64> = 5001..5101;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_two_blocks_share_a_seed() {
        let blocks = [
            DEVELOPMENT,
            HELD_OUT,
            DEMONSTRATIONS,
            LEARNING_HELD_OUT,
            LEARNING_DEVELOPMENT,
            FAMILY,
        ];
        for (i, a) in blocks.iter().enumerate() {
            for b in &blocks[i + 1..] {
                assert!(
                    a.end <= b.start || b.end <= a.start,
                    "{a:?} and {b:?} overlap"
                );
            }
        }
    }
}
