//! The JSON layer under the BOP readers: parsing with Python's numbers, id keys, and typed
//! access to keys with errors that say where in the file.
//!
//! Numbers are parsed correctly rounded (serde_json's `float_roundtrip`), as Python's `json`
//! module, and so bop_toolkit's `inout.load_json`, parses them; integers in a float field are
//! converted to the nearest `f64`, as `np.array(…, np.float64)` does.

use std::path::Path;

use serde::Deserialize;
use serde::de::{Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::value::RawValue;
use serde_json::{Map, Value};

use crate::error::{Error, Result};

/// A JSON object read with its keys in file order and repeats kept (serde_json's own map keeps
/// the last of a repeated key silently, as Python does; a repeated id is an error here).
///
/// Values stay unparsed text (syntax checked), so that each is turned into a tree and into
/// its struct one at a time: the whole file's tree, several times the text, is never held.
pub(crate) struct Entries<'a>(pub(crate) Vec<(String, &'a RawValue)>);

impl<'de: 'a, 'a> Deserialize<'de> for Entries<'a> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        struct EntriesVisitor<'a>(std::marker::PhantomData<&'a ()>);
        impl<'de: 'a, 'a> Visitor<'de> for EntriesVisitor<'a> {
            type Value = Entries<'a>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a JSON object keyed by id")
            }
            fn visit_map<A: MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Entries<'a>, A::Error> {
                // No capacity from the input: the entries grow as they are read.
                let mut entries = Vec::new();
                while let Some((key, value)) = map.next_entry::<String, &'de RawValue>()? {
                    entries.push((key, value));
                }
                Ok(Entries(entries))
            }
        }
        deserializer.deserialize_map(EntriesVisitor(std::marker::PhantomData))
    }
}

/// A JSON list read element by element, each element unparsed text (see [`Entries`]).
pub(crate) struct Items<'a>(pub(crate) Vec<&'a RawValue>);

impl<'de: 'a, 'a> Deserialize<'de> for Items<'a> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        struct ItemsVisitor<'a>(std::marker::PhantomData<&'a ()>);
        impl<'de: 'a, 'a> Visitor<'de> for ItemsVisitor<'a> {
            type Value = Items<'a>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a JSON list")
            }
            fn visit_seq<A: SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> std::result::Result<Items<'a>, A::Error> {
                let mut items = Vec::new();
                while let Some(value) = seq.next_element::<&'de RawValue>()? {
                    items.push(value);
                }
                Ok(Items(items))
            }
        }
        deserializer.deserialize_seq(ItemsVisitor(std::marker::PhantomData))
    }
}

/// The tree of one value of an [`Entries`] or [`Items`], whose syntax is already checked.
pub(crate) fn tree(raw: &RawValue, path: &Path) -> Result<Value> {
    parse(raw.get().as_bytes(), path)
}

/// Parses `bytes` as `T`, with serde_json's syntax errors placed at their line and column.
pub(crate) fn parse<'a, T: Deserialize<'a>>(bytes: &'a [u8], path: &Path) -> Result<T> {
    serde_json::from_slice(bytes).map_err(|e| Error::Json {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        reason: strip_position(&e.to_string()),
    })
}

/// serde_json's message without its trailing ` at line L column C`, which the error states.
fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) => message[..i].to_string(),
        None => message.to_string(),
    }
}

/// Parses a top-level object keyed by ids (`"3": …`): keys in file order, each an id.
///
/// A key is an id when it is ASCII digits (leading zeros allowed), as bop_toolkit's
/// `convert_keys_to_int` takes it, and fits a `u32`. A key given twice (also as `3` and `03`)
/// is an error naming both spellings. `what` names the id (`image`, `object`).
pub(crate) fn parse_id_map<'a>(
    bytes: &'a [u8],
    path: &Path,
    what: &str,
) -> Result<Vec<(u32, &'a RawValue)>> {
    let Entries(entries) = parse(bytes, path)?;
    let mut seen = std::collections::BTreeMap::<u32, String>::new();
    let mut out = Vec::with_capacity(entries.len());
    for (key, value) in entries {
        let id = parse_id_key(&key).ok_or_else(|| Error::JsonField {
            path: path.to_path_buf(),
            at: format!("key `{}`", escape(&key)),
            reason: format!("is not an {what} id (digits, at most {})", u32::MAX),
        })?;
        if let Some(first) = seen.insert(id, key.clone()) {
            return Err(Error::JsonField {
                path: path.to_path_buf(),
                at: format!("key `{}`", escape(&key)),
                reason: format!("{what} {id} is given twice (first as `{}`)", escape(&first)),
            });
        }
        out.push((id, value));
    }
    Ok(out)
}

fn parse_id_key(key: &str) -> Option<u32> {
    if key.is_empty() || !key.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    key.parse().ok()
}

/// A key or string as it may be printed in one line: at most 40 characters, escapes for the rest.
pub(crate) fn escape(text: &str) -> String {
    let mut out: String = text.chars().take(40).flat_map(char::escape_debug).collect();
    if text.chars().count() > 40 {
        out.push('…');
    }
    out
}

/// Where a value is, for errors: the file and a lazily written place (`image 3, annotation 2`).
pub(crate) struct Loc<'a> {
    pub(crate) path: &'a Path,
    pub(crate) at: &'a dyn Fn() -> String,
}

impl Loc<'_> {
    pub(crate) fn err(&self, reason: impl Into<String>) -> Error {
        Error::JsonField {
            path: self.path.to_path_buf(),
            at: (self.at)(),
            reason: reason.into(),
        }
    }

    fn key_err(&self, key: &str, reason: impl Into<String>) -> Error {
        Error::JsonField {
            path: self.path.to_path_buf(),
            at: format!("{}, key `{key}`", (self.at)()),
            reason: reason.into(),
        }
    }

    /// The value as an object.
    pub(crate) fn object<'v>(&self, value: &'v Value) -> Result<&'v Map<String, Value>> {
        value
            .as_object()
            .ok_or_else(|| self.err(format!("is {}, expected an object", kind(value))))
    }

    /// The value as a list.
    pub(crate) fn list<'v>(&self, value: &'v Value) -> Result<&'v [Value]> {
        match value {
            Value::Array(items) => Ok(items),
            _ => Err(self.err(format!("is {}, expected a list", kind(value)))),
        }
    }

    /// A key that must be there.
    pub(crate) fn get<'v>(&self, obj: &'v Map<String, Value>, key: &str) -> Result<&'v Value> {
        obj.get(key).ok_or_else(|| self.key_err(key, "is missing"))
    }

    /// A number key, as `f64`.
    pub(crate) fn f64(&self, obj: &Map<String, Value>, key: &str) -> Result<f64> {
        let value = self.get(obj, key)?;
        number(value)
            .ok_or_else(|| self.key_err(key, format!("is {}, expected a number", kind(value))))
    }

    /// A list key of exactly `N` numbers.
    pub(crate) fn f64s<const N: usize>(
        &self,
        obj: &Map<String, Value>,
        key: &str,
    ) -> Result<[f64; N]> {
        let value = self.get(obj, key)?;
        self.f64s_of(value, key)
    }

    /// A value that must be a list of exactly `N` numbers; `key` names it in errors.
    pub(crate) fn f64s_of<const N: usize>(&self, value: &Value, key: &str) -> Result<[f64; N]> {
        let Value::Array(items) = value else {
            return Err(self.key_err(
                key,
                format!("is {}, expected a list of {N} numbers", kind(value)),
            ));
        };
        if items.len() != N {
            return Err(self.key_err(
                key,
                format!("holds {} values, expected {N} numbers", items.len()),
            ));
        }
        let mut out = [0.0; N];
        for (k, (slot, item)) in out.iter_mut().zip(items).enumerate() {
            *slot = number(item).ok_or_else(|| {
                self.key_err(
                    key,
                    format!("value {k} is {}, expected a number", kind(item)),
                )
            })?;
        }
        Ok(out)
    }

    /// An integer key of at least 0.
    pub(crate) fn u64(&self, obj: &Map<String, Value>, key: &str) -> Result<u64> {
        let value = self.get(obj, key)?;
        value.as_u64().ok_or_else(|| {
            self.key_err(
                key,
                format!("is {}, expected an integer of at least 0", describe(value)),
            )
        })
    }

    /// An id key: an integer 0..=u32::MAX.
    pub(crate) fn u32(&self, obj: &Map<String, Value>, key: &str) -> Result<u32> {
        let value = self.get(obj, key)?;
        value
            .as_u64()
            .and_then(|v| u32::try_from(v).ok())
            .ok_or_else(|| {
                self.key_err(
                    key,
                    format!(
                        "is {}, expected an integer 0..={}",
                        describe(value),
                        u32::MAX
                    ),
                )
            })
    }

    /// A list key of exactly `N` integers (which may be negative).
    pub(crate) fn i64s<const N: usize>(
        &self,
        obj: &Map<String, Value>,
        key: &str,
    ) -> Result<[i64; N]> {
        let value = self.get(obj, key)?;
        let Value::Array(items) = value else {
            return Err(self.key_err(
                key,
                format!("is {}, expected a list of {N} integers", kind(value)),
            ));
        };
        if items.len() != N {
            return Err(self.key_err(
                key,
                format!("holds {} values, expected {N} integers", items.len()),
            ));
        }
        let mut out = [0; N];
        for (k, (slot, item)) in out.iter_mut().zip(items).enumerate() {
            *slot = item.as_i64().ok_or_else(|| {
                self.key_err(
                    key,
                    format!("value {k} is {}, expected an integer", describe(item)),
                )
            })?;
        }
        Ok(out)
    }
}

/// A JSON number as `f64`: floats as parsed (correctly rounded), integers rounded to nearest.
fn number(value: &Value) -> Option<f64> {
    match value {
        Value::Number(n) => n.as_f64(),
        _ => None,
    }
}

/// The kind of a JSON value, as a noun phrase.
pub(crate) fn kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

/// A value for an error about integers: numbers as written, other values by kind.
fn describe(value: &Value) -> String {
    match value {
        Value::Number(n) => n.to_string(),
        _ => kind(value).to_string(),
    }
}
