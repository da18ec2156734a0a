//! Settings that take one of a fixed set of names (a backbone, a precision, a split mode): each
//! such type lists its values with a line about each, so that the CLI builds its flags and help
//! from the library's own list.

/// A type whose values are named.
pub trait Named: Copy + PartialEq + 'static {
    /// Every value, in the order help lists them.
    fn all() -> &'static [Self];
    /// The name a flag or a config key takes.
    fn name(self) -> &'static str;
    /// One line for help.
    fn about(self) -> &'static str;
}

/// `impl Named` for an enum: each variant with its name and its line of help.
macro_rules! impl_named {
    ($ty:ty { $($variant:ident = $name:literal : $about:literal),* $(,)? }) => {
        impl $crate::named::Named for $ty {
            fn all() -> &'static [Self] {
                &[$(<$ty>::$variant),*]
            }
            fn name(self) -> &'static str {
                match self {
                    $(<$ty>::$variant => $name),*
                }
            }
            fn about(self) -> &'static str {
                match self {
                    $(<$ty>::$variant => $about),*
                }
            }
        }
    };
}
pub(crate) use impl_named;
