//! The typed view: a serde Deserializer over the dotted parameter names.

use std::collections::BTreeMap;
use std::fmt;

use serde::de::value::{SeqDeserializer, StrDeserializer};
use serde::de::{self, DeserializeSeed, IntoDeserializer, MapAccess, Visitor};

use super::*;

#[derive(Debug)]
pub(crate) enum Tree<'a> {
    Leaf { name: &'a str, param: &'a Param },
    Group(BTreeMap<&'a str, Tree<'a>>),
}

impl<'a> Tree<'a> {
    pub(crate) fn build(params: &[(&'a str, &'a Param)]) -> Result<Self, String> {
        let mut root = BTreeMap::new();
        for &(name, param) in params {
            let tokens: Vec<&str> = name.split('.').collect();
            let mut map = &mut root;
            for (i, tok) in tokens.iter().enumerate() {
                if i + 1 == tokens.len() {
                    if map.contains_key(tok) {
                        return Err(format!(
                            "parameter `{name}` is also the prefix of other parameters"
                        ));
                    }
                    map.insert(*tok, Tree::Leaf { name, param });
                } else {
                    let entry = map
                        .entry(*tok)
                        .or_insert_with(|| Tree::Group(BTreeMap::new()));
                    match entry {
                        Tree::Group(inner) => map = inner,
                        Tree::Leaf { name: other, .. } => {
                            return Err(format!(
                                "parameter `{other}` is also the prefix of `{name}`"
                            ))
                        }
                    }
                }
            }
        }
        Ok(Tree::Group(root))
    }

    /// The first leaf (for errors about a group).
    fn first_leaf(&self) -> Option<(&'a str, &'a Param)> {
        match self {
            Tree::Leaf { name, param } => Some((name, param)),
            Tree::Group(m) => m.values().find_map(Tree::first_leaf),
        }
    }
}

#[derive(Debug)]
pub(crate) enum DeError {
    /// From serde, not yet tied to a parameter.
    Msg(String),
    /// Tied to a parameter: passed up unchanged.
    Done(Box<ParamsError>),
}

impl fmt::Display for DeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeError::Msg(m) => f.write_str(m),
            DeError::Done(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for DeError {}

impl de::Error for DeError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        DeError::Msg(msg.to_string())
    }
}

fn locate(tree: &Tree<'_>, path: &str, e: DeError) -> DeError {
    match e {
        DeError::Done(_) => e,
        DeError::Msg(reason) => match tree {
            Tree::Leaf { name, param } => DeError::Done(Box::new(ParamsError::Type {
                param: (*name).to_owned(),
                origin: param.origin.clone(),
                reason,
            })),
            Tree::Group(_) => DeError::Done(Box::new(ParamsError::Invalid {
                node: format!("(parameters `{path}.*`)"),
                reason,
            })),
        },
    }
}

fn unknown(tree: &Tree<'_>, path: &str, reason: String) -> DeError {
    let (param, origin) = match tree.first_leaf() {
        Some((name, p)) => (name.to_owned(), p.origin.clone()),
        None => (path.to_owned(), ParamOrigin::Default),
    };
    DeError::Done(Box::new(ParamsError::Unknown {
        param,
        origin,
        reason,
    }))
}

pub(crate) struct TreeDe<'a, 'p> {
    pub(crate) tree: &'a Tree<'a>,
    pub(crate) path: &'p str,
}

struct GroupAccess<'a> {
    iter: std::collections::btree_map::Iter<'a, &'a str, Tree<'a>>,
    pending: Option<(String, &'a Tree<'a>)>,
    path: String,
}

impl<'de, 'a> MapAccess<'de> for GroupAccess<'a> {
    type Error = DeError;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, DeError> {
        let Some((key, tree)) = self.iter.next() else {
            return Ok(None);
        };
        let path = if self.path.is_empty() {
            (*key).to_owned()
        } else {
            format!("{}.{key}", self.path)
        };
        let k = seed
            .deserialize(StrDeserializer::<DeError>::new(key))
            .map_err(|e| match e {
                DeError::Msg(m) => unknown(tree, &path, m),
                done => done,
            })?;
        self.pending = Some((path, tree));
        Ok(Some(k))
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, DeError> {
        let Some((path, tree)) = self.pending.take() else {
            return Err(DeError::Msg("value requested before its key".into()));
        };
        seed.deserialize(TreeDe { tree, path: &path })
            .map_err(|e| locate(tree, &path, e))
    }
}

impl<'de> de::Deserializer<'de> for TreeDe<'_, '_> {
    type Error = DeError;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        match self.tree {
            Tree::Group(map) => visitor.visit_map(GroupAccess {
                iter: map.iter(),
                pending: None,
                path: self.path.to_owned(),
            }),
            Tree::Leaf { param, .. } => match &param.value {
                ParamValue::Bool(b) => visitor.visit_bool(*b),
                ParamValue::Integer(i) => visitor.visit_i64(*i),
                ParamValue::Double(d) => visitor.visit_f64(*d),
                ParamValue::String(s) => visitor.visit_str(s),
                ParamValue::BoolArray(xs) => visit_seq(visitor, xs.iter().copied()),
                ParamValue::IntegerArray(xs) => visit_seq(visitor, xs.iter().copied()),
                ParamValue::DoubleArray(xs) => visit_seq(visitor, xs.iter().copied()),
                ParamValue::StringArray(xs) => visit_seq(visitor, xs.iter().map(String::as_str)),
            },
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        visitor.visit_some(self)
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, DeError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, DeError> {
        match self.tree {
            Tree::Leaf {
                param:
                    Param {
                        value: ParamValue::String(s),
                        ..
                    },
                ..
            } => visitor.visit_enum(StrDeserializer::<DeError>::new(s)),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, DeError> {
        Err(unknown(
            self.tree,
            self.path,
            "the node does not declare it".into(),
        ))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string
        bytes byte_buf unit unit_struct seq tuple tuple_struct map struct identifier
    }
}

fn visit_seq<'de, V, I>(visitor: V, items: I) -> Result<V::Value, DeError>
where
    V: Visitor<'de>,
    I: Iterator,
    I::Item: IntoDeserializer<'de, DeError>,
{
    let mut seq = SeqDeserializer::new(items);
    let value = visitor.visit_seq(&mut seq)?;
    seq.end()?;
    Ok(value)
}
