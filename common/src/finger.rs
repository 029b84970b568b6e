//! Finger identities and a fixed-capacity per-finger map.
//!
//! The paper uses three fingers (thumb, index, middle) but nothing in the types limits the
//! hand to three: a finger is a small index below [`MAX_FINGERS`], so a fourth (ring) or fifth
//! finger is one more entry in the hand description, not a new type. Storage is fixed-size
//! so that the control tick can keep per-finger state without allocating.

use serde::{Deserialize, Serialize};

/// Largest number of fingers any dexlink hand may have (a human hand).
pub const MAX_FINGERS: usize = 5;

/// A finger of the hand: an index into the hand description, `0..MAX_FINGERS`.
///
/// By convention finger 0 is the thumb, 1 the index, 2 the middle, 3 the ring, 4 the little
/// finger. The thumb is the reference finger of the IOP (eq. 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct FingerId(u8);

impl TryFrom<u8> for FingerId {
    type Error = String;
    fn try_from(v: u8) -> Result<Self, String> {
        FingerId::new(v as usize).ok_or_else(|| format!("finger index {v} >= {MAX_FINGERS}"))
    }
}

impl From<FingerId> for u8 {
    fn from(f: FingerId) -> u8 {
        f.0
    }
}

impl FingerId {
    pub const THUMB: FingerId = FingerId(0);
    pub const INDEX: FingerId = FingerId(1);
    pub const MIDDLE: FingerId = FingerId(2);
    pub const RING: FingerId = FingerId(3);
    pub const LITTLE: FingerId = FingerId(4);

    /// A finger from its index, `None` beyond [`MAX_FINGERS`].
    pub const fn new(index: usize) -> Option<FingerId> {
        if index < MAX_FINGERS {
            Some(FingerId(index as u8))
        } else {
            None
        }
    }

    pub const fn index(self) -> usize {
        self.0 as usize
    }

    /// Conventional short name, as used in the hand TOML and in logs (`th`, `in`, `mi`, ...).
    pub const fn short_name(self) -> &'static str {
        match self.0 {
            0 => "th",
            1 => "in",
            2 => "mi",
            3 => "ri",
            _ => "li",
        }
    }

    /// The finger's full name: `thumb`, `index`, `middle`, `ring`, `little`.
    pub const fn name(self) -> &'static str {
        match self.0 {
            0 => "thumb",
            1 => "index",
            2 => "middle",
            3 => "ring",
            _ => "little",
        }
    }

    /// Parse a conventional name: `thumb`/`th`, `index`/`in`, `middle`/`mi`, `ring`/`ri`,
    /// `little`/`li`.
    pub fn from_name(name: &str) -> Option<FingerId> {
        Some(match name {
            "thumb" | "th" => Self::THUMB,
            "index" | "in" => Self::INDEX,
            "middle" | "mi" => Self::MIDDLE,
            "ring" | "ri" => Self::RING,
            "little" | "li" | "pinky" => Self::LITTLE,
            _ => return None,
        })
    }

    /// All finger ids below `n` (at most [`MAX_FINGERS`]).
    pub fn all(n: usize) -> impl Iterator<Item = FingerId> {
        (0..n.min(MAX_FINGERS)).map(|i| FingerId(i as u8))
    }
}

impl std::fmt::Display for FingerId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.short_name())
    }
}

/// A fixed-capacity map from finger to `T`, with the number of fingers of the hand.
/// No heap: the control tick keeps its per-finger state in these.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerMap<T> {
    n: usize,
    items: [T; MAX_FINGERS],
}

impl<T: Copy> FingerMap<T> {
    /// `n` fingers, all set to `value`.
    pub fn splat(n: usize, value: T) -> Self {
        assert!(n <= MAX_FINGERS, "at most {MAX_FINGERS} fingers");
        FingerMap {
            n,
            items: [value; MAX_FINGERS],
        }
    }
}

impl<T> FingerMap<T> {
    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub fn as_slice(&self) -> &[T] {
        &self.items[..self.n]
    }
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.items[..self.n]
    }
    /// The same fingers, each value mapped by `f`.
    pub fn map<U: Copy + Default>(&self, f: impl Fn(&T) -> U) -> FingerMap<U> {
        let mut m = FingerMap::splat(self.n, U::default());
        for (o, i) in m.as_mut_slice().iter_mut().zip(self.as_slice()) {
            *o = f(i);
        }
        m
    }
    pub fn iter(&self) -> impl Iterator<Item = (FingerId, &T)> {
        self.as_slice()
            .iter()
            .enumerate()
            .map(|(i, t)| (FingerId(i as u8), t))
    }
}

impl<T> std::ops::Index<FingerId> for FingerMap<T> {
    type Output = T;
    fn index(&self, f: FingerId) -> &T {
        &self.as_slice()[f.index()]
    }
}

impl<T> std::ops::IndexMut<FingerId> for FingerMap<T> {
    fn index_mut(&mut self, f: FingerId) -> &mut T {
        &mut self.as_mut_slice()[f.index()]
    }
}

/// A map serializes as a sequence of its `len()` values (JSON: an array, one entry per
/// finger), so a record of a three-finger hand reads `[[x, y, z], [x, y, z], [x, y, z]]`.
impl<T: Serialize> Serialize for FingerMap<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.as_slice())
    }
}

/// The inverse of the sequence form; more than [`MAX_FINGERS`] values is an error.
impl<'de, T: Deserialize<'de> + Copy + Default> Deserialize<'de> for FingerMap<T> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Seq<T>(std::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de> + Copy + Default> serde::de::Visitor<'de> for Seq<T> {
            type Value = FingerMap<T>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a sequence of at most {MAX_FINGERS} per-finger values")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Self::Value, A::Error> {
                let mut m = FingerMap::splat(0, T::default());
                while let Some(v) = a.next_element()? {
                    if m.n == MAX_FINGERS {
                        return Err(serde::de::Error::invalid_length(m.n + 1, &self));
                    }
                    m.items[m.n] = v;
                    m.n += 1;
                }
                Ok(m)
            }
        }
        d.deserialize_seq(Seq(std::marker::PhantomData))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bounds() {
        for f in FingerId::all(MAX_FINGERS) {
            assert_eq!(FingerId::from_name(f.short_name()), Some(f));
        }
        assert_eq!(FingerId::new(MAX_FINGERS), None);
        assert_eq!(FingerId::from_name("toe"), None);
    }

    #[test]
    #[should_panic(expected = "index out of bounds")]
    fn map_index_beyond_hand_panics() {
        let m = FingerMap::splat(3, 0u8);
        let _ = m[FingerId::RING];
    }

    #[test]
    fn map_serializes_as_its_fingers_and_refuses_too_many() {
        let mut m = FingerMap::splat(3, [0.0f64; 3]);
        m[FingerId::MIDDLE] = [1.0, 2.0, 3.0];
        let json = serde_json::to_string(&m).unwrap();
        assert_eq!(json, "[[0.0,0.0,0.0],[0.0,0.0,0.0],[1.0,2.0,3.0]]");
        let back: FingerMap<[f64; 3]> = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m);
        assert!(serde_json::from_str::<FingerMap<u8>>("[1,2,3,4,5,6]").is_err());
    }
}
