//! Exact serialisation of floating-point sums for `--cache` entries and shard parts: every
//! `f64` is written as its IEEE-754 bit pattern (`u64`), so NaN, ±∞ and the last bit of a
//! sum survive the round trip and a merged report equals the one-run report byte for byte.
//! Use as `#[serde(with = "crate::batch::bits")]`.

use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A value made of `f64`s with an exact integer representation.
pub trait Bits: Sized {
    /// The representation written.
    type Repr: Serialize + DeserializeOwned;
    /// To the representation.
    fn to_repr(&self) -> Self::Repr;
    /// Back; `None` when the shape is wrong (an array of the wrong length).
    fn from_repr(r: Self::Repr) -> Option<Self>;
}

impl Bits for f64 {
    type Repr = u64;
    fn to_repr(&self) -> u64 {
        self.to_bits()
    }
    fn from_repr(r: u64) -> Option<f64> {
        Some(f64::from_bits(r))
    }
}

impl<const N: usize> Bits for [f64; N] {
    type Repr = Vec<u64>;
    fn to_repr(&self) -> Vec<u64> {
        self.iter().map(|v| v.to_bits()).collect()
    }
    fn from_repr(r: Vec<u64>) -> Option<[f64; N]> {
        let a: [u64; N] = r.try_into().ok()?;
        Some(a.map(f64::from_bits))
    }
}

impl<const N: usize, const M: usize> Bits for [[f64; N]; M] {
    type Repr = Vec<Vec<u64>>;
    fn to_repr(&self) -> Vec<Vec<u64>> {
        self.iter().map(|r| r.to_repr()).collect()
    }
    fn from_repr(r: Vec<Vec<u64>>) -> Option<[[f64; N]; M]> {
        let rows: Vec<[f64; N]> = r
            .into_iter()
            .map(<[f64; N]>::from_repr)
            .collect::<Option<_>>()?;
        rows.try_into().ok()
    }
}

impl Bits for (f64, f64) {
    type Repr = (u64, u64);
    fn to_repr(&self) -> (u64, u64) {
        (self.0.to_bits(), self.1.to_bits())
    }
    fn from_repr(r: (u64, u64)) -> Option<(f64, f64)> {
        Some((f64::from_bits(r.0), f64::from_bits(r.1)))
    }
}

impl<T: Bits> Bits for Option<T> {
    type Repr = Option<T::Repr>;
    fn to_repr(&self) -> Option<T::Repr> {
        self.as_ref().map(T::to_repr)
    }
    fn from_repr(r: Option<T::Repr>) -> Option<Option<T>> {
        match r {
            None => Some(None),
            Some(v) => T::from_repr(v).map(Some),
        }
    }
}

/// Serialises `v` as its bit patterns.
pub fn serialize<T: Bits, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    v.to_repr().serialize(s)
}

/// Reads back what [`serialize`] wrote.
pub fn deserialize<'de, T: Bits, D: Deserializer<'de>>(d: D) -> Result<T, D::Error> {
    let r = T::Repr::deserialize(d)?;
    T::from_repr(r).ok_or_else(|| D::Error::custom("array of the wrong length"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, Deserialize, PartialEq, Debug)]
    struct S {
        #[serde(with = "super")]
        a: [f64; 3],
        #[serde(with = "super")]
        b: Option<(f64, f64)>,
        #[serde(with = "super")]
        c: [[f64; 2]; 2],
    }

    #[test]
    fn non_finite_and_last_bits_survive() {
        let v = S {
            a: [f64::NAN, f64::INFINITY, 0.1 + 0.2],
            b: Some((-0.0, f64::MIN_POSITIVE)),
            c: [[1.0, f64::NEG_INFINITY], [3.0, 4.0]],
        };
        let back: S = serde_json::from_str(&serde_json::to_string(&v).unwrap()).unwrap();
        assert_eq!(back.a[0].to_bits(), f64::NAN.to_bits());
        assert_eq!(back.a[1..], v.a[1..]);
        assert_eq!(back.b.unwrap().0.to_bits(), (-0.0f64).to_bits());
        assert_eq!(back.c, v.c);
        let short = r#"{"a":[1,2],"b":null,"c":[[1,2],[3,4]]}"#;
        assert!(serde_json::from_str::<S>(short).is_err());
    }
}
