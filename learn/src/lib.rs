//! # dexlink-learn
//!
//! Imitation learning from dexlink's recordings, the paper's section III-C. Where it sits:
//! the robot station records every control tick (`/dexlink/tick`, [`TickRecord`]) into
//! MCAP; [`dataset`] reads those files back into state-action pairs (state: joint angles,
//! the fingertip 6-axis sensors, the object's pose; action: the joint angles IK gives for
//! the operator command `x_o` or the constrained command `x_g`); [`train`] fits the
//! behavior-cloning MLP of eq. (8) on the CPU with candle; [`policy`] is the trained
//! network with its normalisation, saved and loaded as one safetensors file, and is what an
//! evaluator runs in place of the operator; [`stats`] has the paper's bootstrap.
//!
//! The state is built by one function, [`features::frame`], from a [`TickRecord`], both
//! when reading a recording and when the policy runs live (the evaluator fills a record
//! each tick the way the station does): what the policy sees at run time is what it was
//! trained on.
//!
//! [`TickRecord`]: dexlink_common::record::TickRecord

pub mod dataset;
pub mod features;
pub mod policy;
pub mod stats;
pub mod train;
