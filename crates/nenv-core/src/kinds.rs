//! The `kinds!` macro: an enum of named choices (samplers, radiance sources, filters, engines)
//! declared once with the names the command line, scene files and tables use.
//!
//! It lives in its own file and uses nothing of the crate but [`crate::NenvError`], so that every
//! module that declares a kind ([`crate::method`], [`crate::lookup`], [`crate::neural`]) can use it
//! without an import loop.

/// Declares a kind enum with its names: the name (command line, scene files, tables) and any
/// aliases accepted when parsing, once per variant. Generates the serde and clap derives,
/// [`std::fmt::Display`], [`std::str::FromStr`], `name()` and `all()`.
macro_rules! kinds {
    (
        $(#[$meta:meta])*
        pub enum $ty:ident ($what:literal) {
            $( $(#[$vmeta:meta])* $var:ident = $name:literal $(| $alias:literal)* ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(
            Clone, Copy, Debug, PartialEq, Eq, Hash,
            ::serde::Serialize, ::serde::Deserialize, ::clap::ValueEnum,
        )]
        pub enum $ty {
            $(
                $(#[$vmeta])*
                #[serde(rename = $name $(, alias = $alias)*)]
                #[value(name = $name $(, alias = $alias)*)]
                $var,
            )+
        }

        impl $ty {
            /// Every kind, in declaration order.
            pub fn all() -> &'static [$ty] {
                &[$($ty::$var),+]
            }

            /// The name used on the command line, in scene files and in tables.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$var => $name),+
                }
            }
        }

        impl ::std::fmt::Display for $ty {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl ::std::str::FromStr for $ty {
            type Err = $crate::NenvError;

            fn from_str(s: &str) -> $crate::Result<Self> {
                <$ty as ::clap::ValueEnum>::from_str(s, true).map_err(|_| {
                    let names: Vec<&str> = Self::all().iter().map(|k| k.name()).collect();
                    $crate::NenvError::InvalidArgument(format!(
                        "unknown {} '{s}' (expected one of: {})",
                        $what,
                        names.join(", ")
                    ))
                })
            }
        }
    };
}

pub(crate) use kinds;
