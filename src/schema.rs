//! The one parameter schema (issue 13 item 4). Each parameter struct lists its keys once, in a
//! [`Field`] table next to its definition, with the struct's `Default` as the only defaults;
//! every front end sets values by key and text through [`Schema::set`]: TOML `[fluid]`, the C
//! ABI's parameter builder (and so the LAMMPS fix), Python keywords. The table parses the text
//! (numbers, whole numbers, named choices, vectors, `none`) one way per kind; ranges are checked
//! where the values are used (`FluidParams::to_lattice`, `Coupling::new`), once.
//!
//! Text forms: numbers as Rust or C write them (`0.1`, `1e-4`); vectors as components separated
//! by spaces or commas, optionally in brackets (`1 2 3`, `[1, 2, 3]`); an absent optional value
//! as `none`. [`Schema::get`] writes every value in a form `set` reads back to the same bits.

use crate::error::{Error, Result};

/// One key of a parameter struct `T`.
pub struct Field<T> {
    /// The key (as in TOML, Python and the C builder).
    pub name: &'static str,
    /// A second spelling (e.g. LAMMPS's `ghost` for `ghost_modes`).
    pub alias: Option<&'static str>,
    /// What the value is, for listings (the error messages say it too).
    pub help: &'static str,
    /// Parse `value` (text as written) into `T`; errors name `key` as the caller spelled it.
    pub set: fn(&mut T, key: &str, value: &str) -> Result<()>,
    /// The value as text that `set` reads back exactly.
    pub get: fn(&T) -> String,
}

/// A struct whose fields are set by key. Implement [`Schema::try_set`], [`Schema::try_get`] and
/// [`Schema::keys`] (with [`Field`] tables: [`table_set`], [`table_get`]); `set` and `get` are
/// the front ends' calls.
pub trait Schema: Clone {
    /// Set `key` from `value`; `None` if this struct has no such key.
    fn try_set(&mut self, key: &str, value: &str) -> Option<Result<()>>;
    /// `key`'s value as text; `None` if there is no such key.
    fn try_get(&self, key: &str) -> Option<String>;
    /// Every key, in documentation order (aliases not included).
    fn keys() -> Vec<&'static str>;

    /// Set `key` from the text `value`. An unknown key is an error naming it and listing the
    /// valid ones; a bad value names key, value and what is accepted. On error nothing changes.
    fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let mut next = self.clone();
        match next.try_set(key, value.trim()) {
            Some(Ok(())) => {
                *self = next;
                Ok(())
            }
            Some(Err(e)) => Err(e),
            None => Err(unknown_key(key, value, &Self::keys())),
        }
    }

    /// `key`'s value as text (`set(key, get(key))` changes nothing).
    fn get(&self, key: &str) -> Result<String> {
        self.try_get(key)
            .ok_or_else(|| unknown_key(key, "", &Self::keys()))
    }

    /// `self` with the `(key, value)` pairs set in order (the first error stops).
    fn with<'a>(mut self, pairs: impl IntoIterator<Item = (&'a str, &'a str)>) -> Result<Self> {
        for (k, v) in pairs {
            self.set(k, v)?;
        }
        Ok(self)
    }
}

/// `impl Schema for T` of a struct whose keys are its `T::FIELDS` table of [`Field`]s.
macro_rules! table_schema {
    ($t:ty) => {
        impl $crate::schema::Schema for $t {
            fn try_set(&mut self, key: &str, value: &str) -> Option<$crate::error::Result<()>> {
                $crate::schema::table_set(Self::FIELDS, self, key, value)
            }
            fn try_get(&self, key: &str) -> Option<String> {
                $crate::schema::table_get(Self::FIELDS, self, key)
            }
            fn keys() -> Vec<&'static str> {
                $crate::schema::table_keys(Self::FIELDS)
            }
        }
    };
}
pub(crate) use table_schema;

/// [`Schema::try_set`] from a table.
pub fn table_set<T>(fields: &[Field<T>], t: &mut T, key: &str, value: &str) -> Option<Result<()>> {
    find(fields, key).map(|f| (f.set)(t, key, value))
}

/// [`Schema::try_get`] from a table.
pub fn table_get<T>(fields: &[Field<T>], t: &T, key: &str) -> Option<String> {
    find(fields, key).map(|f| (f.get)(t))
}

/// The names of a table, for [`Schema::keys`].
pub fn table_keys<T>(fields: &[Field<T>]) -> Vec<&'static str> {
    fields.iter().map(|f| f.name).collect()
}

fn find<'a, T>(fields: &'a [Field<T>], key: &str) -> Option<&'a Field<T>> {
    fields
        .iter()
        .find(|f| f.name == key || f.alias == Some(key))
}

/// The error for a key no struct has.
pub fn unknown_key(key: &str, value: &str, keys: &[&str]) -> Error {
    Error::param(
        key,
        value,
        format!(
            "unknown keyword '{key}'; the keywords are {}",
            keys.join(", ")
        ),
    )
}

/// Two schemas set as one: a key goes to the first that has it.
impl<A: Schema, B: Schema> Schema for (A, B) {
    fn try_set(&mut self, key: &str, value: &str) -> Option<Result<()>> {
        self.0
            .try_set(key, value)
            .or_else(|| self.1.try_set(key, value))
    }
    fn try_get(&self, key: &str) -> Option<String> {
        self.0.try_get(key).or_else(|| self.1.try_get(key))
    }
    fn keys() -> Vec<&'static str> {
        let mut k = A::keys();
        k.extend(B::keys().into_iter().filter(|b| !A::keys().contains(b)));
        k
    }
}

/// The worker threads of an engine object (0: all cores), the `threads` key.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Threads(pub usize);

impl Threads {
    pub const FIELDS: &'static [Field<Threads>] = &[Field {
        name: "threads",
        alias: None,
        help: "worker threads, a whole number >= 0 (0: all cores)",
        set: |t, k, v| {
            let n = whole(k, v, "0: all cores")?;
            t.0 = usize::try_from(n)
                .map_err(|_| Error::param(k, v, "more threads than addresses"))?;
            Ok(())
        },
        get: |t| t.0.to_string(),
    }];
}

impl Schema for Threads {
    fn try_set(&mut self, key: &str, value: &str) -> Option<Result<()>> {
        table_set(Self::FIELDS, self, key, value)
    }
    fn try_get(&self, key: &str) -> Option<String> {
        table_get(Self::FIELDS, self, key)
    }
    fn keys() -> Vec<&'static str> {
        table_keys(Self::FIELDS)
    }
}

/// A named choice (an enum with one spelling per variant), parsed and written one way.
pub trait Choice: Copy + PartialEq + 'static {
    /// Every variant with its name.
    const NAMES: &'static [(&'static str, Self)];

    /// The variant named `value`, or an error naming `key` and listing the names.
    fn parse_named(key: &str, value: &str) -> Result<Self> {
        Self::NAMES
            .iter()
            .find(|(n, _)| *n == value)
            .map(|&(_, v)| v)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::NAMES.iter().map(|(n, _)| *n).collect();
                let list = match names.split_last() {
                    Some((last, rest)) if !rest.is_empty() => {
                        format!("{} or {last}", rest.join(", "))
                    }
                    _ => names.join(""),
                };
                let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
                Error::param(
                    key,
                    value,
                    format!(
                        "{key} must be {list}, got '{value}' (one of {})",
                        quoted.join(", ")
                    ),
                )
            })
    }

    /// The name of the variant.
    fn named(self) -> &'static str {
        Self::NAMES
            .iter()
            .find(|(_, v)| *v == self)
            .map(|(n, _)| *n)
            .expect("every variant is in NAMES")
    }
}

/// A number (f64): the whole text, as `str::parse` reads it (`inf`, `nan` included; ranges are
/// the user's business).
pub fn number(key: &str, value: &str) -> Result<f64> {
    value
        .parse::<f64>()
        .map_err(|_| Error::param(key, value, format!("{key} expects a number, got '{value}'")))
}

/// A whole number in 0 ..= 2⁶⁴ − 1; `note` is appended to the message (what 0 means, say).
pub fn whole(key: &str, value: &str, note: &str) -> Result<u64> {
    value.parse::<u64>().map_err(|_| {
        Error::param(
            key,
            value,
            format!("{key} expects a whole number >= 0, got '{value}' ({note})"),
        )
    })
}

/// The text of an optional number: `none` or a number.
pub fn optional_number(key: &str, value: &str) -> Result<Option<f64>> {
    if value == "none" {
        return Ok(None);
    }
    number(key, value).map(Some).map_err(|_| {
        Error::param(
            key,
            value,
            format!("{key} expects a number or none, got '{value}'"),
        )
    })
}

/// The components of a vector: separated by spaces or commas, optionally in brackets.
fn components(value: &str) -> Vec<&str> {
    let inner = value
        .trim()
        .trim_start_matches(['[', '('])
        .trim_end_matches([']', ')']);
    inner
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|s| !s.is_empty())
        .collect()
}

/// Three numbers.
pub fn vector3(key: &str, value: &str) -> Result<[f64; 3]> {
    let c = components(value);
    let bad = || {
        Error::param(
            key,
            value,
            format!("{key} expects 3 numbers, got '{value}'"),
        )
    };
    if c.len() != 3 {
        return Err(bad());
    }
    let mut out = [0.0; 3];
    for (o, s) in out.iter_mut().zip(&c) {
        *o = s.parse::<f64>().map_err(|_| bad())?;
    }
    Ok(out)
}

/// Three whole numbers.
pub fn whole3(key: &str, value: &str) -> Result<[usize; 3]> {
    let c = components(value);
    let bad = || {
        Error::param(
            key,
            value,
            format!("{key} expects 3 whole numbers >= 0, got '{value}'"),
        )
    };
    if c.len() != 3 {
        return Err(bad());
    }
    let mut out = [0; 3];
    for (o, s) in out.iter_mut().zip(&c) {
        *o = s.parse::<usize>().map_err(|_| bad())?;
    }
    Ok(out)
}

/// Text of a number that [`number`] reads back to the same bits.
pub fn text(v: f64) -> String {
    format!("{v}")
}

/// Text of a vector that [`vector3`] (or [`whole3`]) reads back.
pub fn text3<T: std::fmt::Display>(v: &[T; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// Text of an optional number.
pub fn text_optional(v: Option<f64>) -> String {
    v.map_or_else(|| "none".into(), text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vectors_read_spaces_commas_brackets() {
        for s in ["1 2 3", "1,2,3", "[1, 2, 3]", "(1, 2,3)", " 1  2\t3 "] {
            assert_eq!(vector3("v", s).unwrap(), [1.0, 2.0, 3.0], "{s}");
        }
        for s in ["1 2", "1 2 3 4", "1 x 3", ""] {
            let e = vector3("v", s).unwrap_err().to_string();
            assert!(
                e.contains(&format!("v expects 3 numbers, got '{s}'")),
                "{e}"
            );
        }
        assert!(whole3("shape", "4 -1 4").is_err());
    }

    #[test]
    fn numbers_round_trip_bitwise() {
        for v in [
            0.1,
            1.0 / 6.0,
            1e-300,
            -2.5e17,
            f64::MIN_POSITIVE,
            123456789.0,
        ] {
            assert_eq!(number("x", &text(v)).unwrap().to_bits(), v.to_bits());
        }
        assert!(number("x", &text(f64::INFINITY)).unwrap().is_infinite());
        assert!(number("x", &text(f64::NAN)).unwrap().is_nan());
    }
}
