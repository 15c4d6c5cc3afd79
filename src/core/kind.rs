//! Stable reason names: fieldless enums whose variants count failures of a
//! kind (a rejected draw, a refused cut, a distractor left out) and show and
//! serialise as a fixed phrase.
//!
//! The phrase is the enum's `as_str()`. It is the key in reports and JSON
//! files, so it never changes for an existing variant. Maps keyed by such an
//! enum iterate (and serialise) in the order of their phrases.

/// Declares a fieldless reason enum: each variant with its phrase, plus
/// `ALL`, `as_str`, `Display`, `Ord` (by phrase) and `Serialize` (as the
/// phrase, so it can key a JSON map).
macro_rules! kinds {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident => $phrase:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        #[non_exhaustive]
        $vis enum $name {
            $( $(#[$vmeta])* $variant, )+
        }

        impl $name {
            /// Every kind, in declaration order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            /// The stable phrase (report and JSON key, display).
            pub fn as_str(self) -> &'static str {
                match self {
                    $( Self::$variant => $phrase, )+
                }
            }
        }

        $crate::core::kind::phrase_traits!($name);
    };
}

/// `Display`, `Ord` and `PartialOrd` (by phrase) and `Serialize` (as the
/// phrase) for a type with `fn as_str(self) -> &'static str`: what makes a
/// reason a stable counting key.
macro_rules! phrase_traits {
    ($name:ty) => {
        impl ::std::fmt::Display for $name {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl ::std::cmp::Ord for $name {
            fn cmp(&self, other: &Self) -> ::std::cmp::Ordering {
                self.as_str().cmp(other.as_str())
            }
        }

        impl ::std::cmp::PartialOrd for $name {
            fn partial_cmp(&self, other: &Self) -> Option<::std::cmp::Ordering> {
                Some(self.cmp(other))
            }
        }

        impl ::serde::Serialize for $name {
            fn serialize<S: ::serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }
    };
}

pub(crate) use kinds;
pub(crate) use phrase_traits;

#[cfg(test)]
mod tests {
    kinds! {
        /// Test kinds.
        enum Demo {
            /// b.
            B => "beta",
            /// a.
            A => "alpha",
        }
    }

    #[test]
    fn kinds_order_show_and_serialise_by_phrase() {
        let mut m = std::collections::BTreeMap::new();
        m.insert(Demo::B, 1);
        m.insert(Demo::A, 2);
        assert_eq!(serde_json::to_string(&m).expect("json"), r#"{"alpha":2,"beta":1}"#);
        assert_eq!(Demo::ALL, &[Demo::B, Demo::A]);
        assert_eq!(Demo::A.to_string(), "alpha");
    }
}
