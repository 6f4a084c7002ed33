//! JSON written straight from a message struct, byte for byte what `serde_json::to_writer`
//! writes for it, without serde's per-field machinery.
//!
//! A simulated run's log must keep up with the simulation (under 5 % of its wall time). Profiled on `hover`,
//! serde_json spent a fifth of the writer's time escaping field names (it scans every key
//! byte by byte for characters to escape, on every message) and only a twelfth formatting
//! numbers. Here each struct's keys are literals joined at compile time (`"{\"t\":"`, …),
//! written with one copy; numbers go through the same formatters serde_json uses (`zmij`
//! for `f64`, `itoa` for integers), a non-finite `f64` as `null`, strings with serde_json's
//! escaping. [`json_messages!`] declares a struct once and derives its `Serialize`, its
//! [`WriteJson`] and its [`JsonSchema`]; the tests check that the writers agree and that what
//! they write conforms to the schema.

/// A value that writes itself as compact JSON, exactly as `serde_json::to_writer` would.
pub trait WriteJson {
    /// Appends the value's JSON to `out`.
    fn write_json(&self, out: &mut Vec<u8>);
}

/// A type's JSON schema, generated from the declaration its [`WriteJson`] comes from, so a
/// message and its schema cannot drift apart.
pub trait JsonSchema {
    /// The schema of the type's JSON (an `f64` is a `number`; a non-finite one is written as
    /// `null`).
    fn json_schema() -> serde_json::Value;
}

macro_rules! schemas {
    ($($t:ty => $name:literal),* $(,)?) => {$(
        impl JsonSchema for $t {
            fn json_schema() -> serde_json::Value {
                serde_json::json!({"type": $name})
            }
        }
    )*};
}
schemas!(f64 => "number", bool => "boolean", u8 => "integer", u16 => "integer", u32 => "integer",
    u64 => "integer", usize => "integer", str => "string", String => "string");

/// The element of the always-empty arrays of Foxglove fields this project leaves empty
/// (`arrows`, `deletions`, …): objects in Foxglove's schemas, none written here.
impl JsonSchema for () {
    fn json_schema() -> serde_json::Value {
        serde_json::json!({"type": "object", "properties": {}})
    }
}

/// The schema key listing the fields a message has but its schema does not describe.
pub const UNDESCRIBED: &str = "x-undescribed";

/// Whether Foxglove's JSON-schema reader takes `schema` as a field's type: booleans, strings,
/// numbers, integers, objects, and arrays of those — not arrays of arrays (it refuses the
/// whole channel then). A field it would refuse is left out of its message's `properties`
/// (JSON schema allows fields it does not describe) and named under [`UNDESCRIBED`].
pub fn foxglove_field(schema: &serde_json::Value) -> bool {
    let scalar_or_object = |s: &serde_json::Value| {
        matches!(
            s["type"].as_str(),
            Some("boolean" | "string" | "number" | "integer" | "object")
        )
    };
    match schema["type"].as_str() {
        Some("array") => scalar_or_object(&schema["items"]),
        _ => scalar_or_object(schema),
    }
}

impl<T: JsonSchema + ?Sized> JsonSchema for &T {
    fn json_schema() -> serde_json::Value {
        T::json_schema()
    }
}

fn array_schema<T: JsonSchema>() -> serde_json::Value {
    object_schema("array", "items", T::json_schema())
}

/// `{"type": kind, key: inner}`, with `inner` moved in: `json!` would copy it by serializing
/// it, once per level of nesting (the scene's schema cost a log ≈ 0.4 ms that way).
pub fn object_schema(kind: &str, key: &str, inner: serde_json::Value) -> serde_json::Value {
    let mut schema = serde_json::Map::new();
    schema.insert("type".to_owned(), kind.into());
    schema.insert(key.to_owned(), inner);
    serde_json::Value::Object(schema)
}

impl<T: JsonSchema> JsonSchema for [T] {
    fn json_schema() -> serde_json::Value {
        array_schema::<T>()
    }
}

impl<T: JsonSchema, const N: usize> JsonSchema for [T; N] {
    fn json_schema() -> serde_json::Value {
        array_schema::<T>()
    }
}

impl<T: JsonSchema> JsonSchema for Vec<T> {
    fn json_schema() -> serde_json::Value {
        array_schema::<T>()
    }
}

impl WriteJson for f64 {
    #[inline]
    fn write_json(&self, out: &mut Vec<u8>) {
        if self.is_finite() {
            out.extend_from_slice(zmij::Buffer::new().format_finite(*self).as_bytes());
        } else {
            out.extend_from_slice(b"null");
        }
    }
}

impl WriteJson for bool {
    #[inline]
    fn write_json(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(if *self { b"true" } else { b"false" });
    }
}

macro_rules! integers {
    ($($t:ty),*) => {$(
        impl WriteJson for $t {
            #[inline]
            fn write_json(&self, out: &mut Vec<u8>) {
                out.extend_from_slice(itoa::Buffer::new().format(*self).as_bytes());
            }
        }
    )*};
}
integers!(u8, u16, u32, u64, usize);

/// `()` as serde writes it: `null` (only ever inside the empty arrays of unused fields).
impl WriteJson for () {
    fn write_json(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(b"null");
    }
}

impl WriteJson for str {
    fn write_json(&self, out: &mut Vec<u8>) {
        // The names and statuses written here never need escaping: copy them. Anything else
        // goes through serde_json's own escaping, so the bytes stay serde_json's.
        if self.bytes().all(|b| b >= 0x20 && b != b'"' && b != b'\\') {
            out.reserve(self.len() + 2);
            out.push(b'"');
            out.extend_from_slice(self.as_bytes());
            out.push(b'"');
        } else if serde_json::to_writer(&mut *out, self).is_err() {
            // Writing into a Vec cannot fail; should it, the value is still valid JSON.
            out.extend_from_slice(b"null");
        }
    }
}

impl WriteJson for String {
    #[inline]
    fn write_json(&self, out: &mut Vec<u8>) {
        self.as_str().write_json(out);
    }
}

impl<T: WriteJson + ?Sized> WriteJson for &T {
    #[inline]
    fn write_json(&self, out: &mut Vec<u8>) {
        (**self).write_json(out);
    }
}

impl<T: WriteJson> WriteJson for [T] {
    fn write_json(&self, out: &mut Vec<u8>) {
        out.push(b'[');
        for (i, item) in self.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            item.write_json(out);
        }
        out.push(b']');
    }
}

impl<T: WriteJson, const N: usize> WriteJson for [T; N] {
    #[inline]
    fn write_json(&self, out: &mut Vec<u8>) {
        self.as_slice().write_json(out);
    }
}

impl<T: WriteJson> WriteJson for Vec<T> {
    #[inline]
    fn write_json(&self, out: &mut Vec<u8>) {
        self.as_slice().write_json(out);
    }
}

/// The key of a field: its name, or the literal given after `as`.
macro_rules! json_key {
    ($field:ident) => {
        stringify!($field)
    };
    ($field:ident $key:literal) => {
        $key
    };
}

/// Declares message structs (fields `name: Type` or `name as "key": Type`) with
/// `#[derive(serde::Serialize)]`, a [`WriteJson`] that writes the same bytes (fields in order,
/// each key a compile-time literal) and their [`JsonSchema`].
macro_rules! json_messages {
    ($(
        $(#[$meta:meta])*
        pub struct $name:ident $(<$lt:lifetime>)? {
            $( $field:ident $(as $key:literal)? : $ty:ty ),* $(,)?
        }
    )*) => {$(
        $(#[$meta])*
        #[derive(serde::Serialize)]
        pub struct $name $(<$lt>)? {
            $( $(#[serde(rename = $key)])? pub $field: $ty, )*
        }

        impl $(<$lt>)? $crate::log::json::WriteJson for $name $(<$lt>)? {
            fn write_json(&self, out: &mut Vec<u8>) {
                // Every field is written after a comma; the first comma becomes the brace.
                let start = out.len();
                $(
                    out.extend_from_slice(
                        concat!(",\"", $crate::log::json::json_key!($field $($key)?), "\":")
                            .as_bytes(),
                    );
                    $crate::log::json::WriteJson::write_json(&self.$field, out);
                )*
                if out.len() == start {
                    out.push(b'{');
                } else {
                    out[start] = b'{';
                }
                out.push(b'}');
            }
        }

        impl $(<$lt>)? $crate::log::json::JsonSchema for $name $(<$lt>)? {
            fn json_schema() -> serde_json::Value {
                #[allow(unused_mut)] // a struct without fields
                let mut properties = serde_json::Map::new();
                #[allow(unused_mut)]
                let mut undescribed: Vec<&str> = Vec::new();
                $(
                    let key = $crate::log::json::json_key!($field $($key)?);
                    let schema = <$ty as $crate::log::json::JsonSchema>::json_schema();
                    if $crate::log::json::foxglove_field(&schema) {
                        properties.insert(key.to_owned(), schema);
                    } else {
                        undescribed.push(key);
                    }
                )*
                let mut schema = $crate::log::json::object_schema(
                    "object",
                    "properties",
                    serde_json::Value::Object(properties),
                );
                if !undescribed.is_empty() {
                    schema[$crate::log::json::UNDESCRIBED] = serde_json::json!(undescribed);
                }
                schema
            }
        }
    )*};
}

pub(crate) use {json_key, json_messages};

/// Whether `value` has the shape `schema` describes (the subset of JSON schema generated
/// here); `null` stands in for a non-finite number.
pub fn conforms(value: &serde_json::Value, schema: &serde_json::Value) -> bool {
    use serde_json::Value;
    match (schema["type"].as_str(), value) {
        (Some("number"), Value::Number(_) | Value::Null) => true,
        (Some("integer"), Value::Number(n)) => n.is_u64() || n.is_i64(),
        (Some("boolean"), Value::Bool(_)) => true,
        (Some("string"), Value::String(_)) => true,
        (Some("null"), Value::Null) => true,
        (Some("array"), Value::Array(items)) => {
            items.iter().all(|item| conforms(item, &schema["items"]))
        }
        (Some("object"), Value::Object(fields)) => {
            let Some(properties) = schema["properties"].as_object() else {
                return false;
            };
            let undescribed = |key: &str| {
                schema[UNDESCRIBED]
                    .as_array()
                    .is_some_and(|keys| keys.iter().any(|k| k == key))
            };
            properties.keys().all(|key| fields.contains_key(key))
                && fields.iter().all(|(key, field)| match properties.get(key) {
                    Some(s) => conforms(field, s),
                    None => undescribed(key),
                })
        }
        _ => false,
    }
}

/// `Ok` when Foxglove's JSON-schema reader (`parseJsonSchema` of its `mcap-support`) takes
/// `schema` as a message's; else the path of the first field it would refuse.
pub fn foxglove_readable(schema: &serde_json::Value) -> Result<(), String> {
    fn object(schema: &serde_json::Value, path: &str) -> Result<(), String> {
        if schema["type"] != "object" {
            return Err(format!("{path}: not an object"));
        }
        let Some(properties) = schema["properties"].as_object() else {
            return Err(format!("{path}: no properties"));
        };
        for (name, field) in properties {
            let path = format!("{path}.{name}");
            let items = &field["items"];
            match (field["type"].as_str(), items["type"].as_str()) {
                (Some("boolean" | "string" | "number" | "integer"), _) => {}
                (Some("object"), _) => object(field, &path)?,
                (Some("array"), Some("boolean" | "string" | "number" | "integer")) => {}
                (Some("array"), Some("object")) => object(items, &path)?,
                (kind, item) => return Err(format!("{path}: type {kind:?} of items {item:?}")),
            }
            if field["type"] == "string" && !field["contentEncoding"].is_null() {
                return Err(format!("{path}: a content encoding"));
            }
        }
        Ok(())
    }
    object(schema, "")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fast(value: &impl WriteJson) -> String {
        let mut out = Vec::new();
        value.write_json(&mut out);
        String::from_utf8(out).expect("utf-8")
    }

    fn serde(value: &impl serde::Serialize) -> String {
        serde_json::to_string(value).expect("serializes")
    }

    #[test]
    fn numbers_are_written_as_serde_json_writes_them() {
        let specials = [
            0.0,
            -0.0,
            1.0,
            -1.5,
            0.1,
            1e-7,
            1.0e21,
            123456789.0,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::MIN,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            std::f64::consts::PI,
        ];
        for v in specials {
            assert_eq!(fast(&v), serde(&v), "{v:e}");
        }
        // A spread of magnitudes and digits.
        let mut x = 0x9e37_79b9_7f4a_7c15_u64;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let v = f64::from_bits(x);
            assert_eq!(fast(&v), serde(&v), "{v:e}");
        }
        for v in [0_u64, 9, 10, 4_294_967_296, u64::MAX] {
            assert_eq!(fast(&v), serde(&v));
        }
        assert_eq!(fast(&usize::MAX), serde(&usize::MAX));
        assert_eq!(fast(&255_u8), serde(&255_u8));
        assert_eq!(fast(&true), serde(&true));
        assert_eq!(fast(&false), serde(&false));
    }

    #[test]
    fn strings_are_escaped_as_serde_json_escapes_them() {
        for s in [
            "",
            "vehicle0/prediction",
            "MaxIterations",
            "quote \" backslash \\ slash /",
            "tab\tnewline\ncontrol\u{1}\u{1f} del\u{7f}",
            "ünïcødé ✈ 🚁",
        ] {
            assert_eq!(fast(&s), serde(&s), "{s:?}");
            assert_eq!(fast(&s.to_owned()), serde(&s.to_owned()));
        }
    }

    json_messages! {
        /// Every kind of field the log's messages use.
        pub struct Inner {
            a: f64,
            flag: bool,
        }

        pub struct Outer<'a> {
            t: f64,
            kind as "type": u8,
            name: &'a str,
            owned: String,
            inner: Inner,
            points: Vec<Inner>,
            pairs: &'a [[f64; 2]],
            empty: [(); 0],
            count: usize,
        }

        pub struct Nothing {}
    }

    #[test]
    fn declared_messages_are_written_as_serde_json_writes_them() {
        let pairs = [[1.0, -2.5e-9], [f64::NAN, 3.0]];
        let message = Outer {
            t: 12.345,
            kind: 3,
            name: "a \"name\"",
            owned: "owned".to_owned(),
            inner: Inner {
                a: -0.0,
                flag: true,
            },
            points: vec![
                Inner {
                    a: 1e300,
                    flag: false,
                },
                Inner {
                    a: f64::INFINITY,
                    flag: true,
                },
            ],
            pairs: &pairs,
            empty: [],
            count: 7,
        };
        assert_eq!(fast(&message), serde(&message));
        let written: serde_json::Value = serde_json::from_str(&fast(&message)).expect("JSON");
        assert!(conforms(&written, &Outer::json_schema()), "{written}");
        // Foxglove reads the schema; the arrays of arrays it would refuse are named, not
        // described, and the always-empty arrays are of objects.
        assert_eq!(foxglove_readable(&Outer::json_schema()), Ok(()));
        assert_eq!(
            Outer::json_schema()[UNDESCRIBED],
            serde_json::json!(["pairs"])
        );
        assert_eq!(
            Outer::json_schema()["properties"]["empty"]["items"]["type"],
            "object"
        );
        let mut refused = Outer::json_schema();
        refused["properties"]["pairs"] = <&[[f64; 2]]>::json_schema();
        assert!(foxglove_readable(&refused).is_err());
        // The schema names the renamed key, and a wrong shape does not conform.
        assert_eq!(
            Outer::json_schema()["properties"]["type"]["type"],
            "integer"
        );
        let mut wrong = written.clone();
        wrong["inner"]["flag"] = serde_json::json!(1.0);
        assert!(!conforms(&wrong, &Outer::json_schema()));
        assert_eq!(fast(&Nothing {}), serde(&Nothing {}));
        let empty = Outer {
            points: Vec::new(),
            pairs: &[],
            ..message
        };
        assert_eq!(fast(&empty), serde(&empty));
    }
}
