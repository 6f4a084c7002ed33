//! Per-stage storage: `[E; T]` for a compile-time horizon, `Vec<E>` for a run-time one.

use core::fmt::Debug;

/// Horizon length and the container used for per-stage data.
///
/// The solver is written once against this trait; [`ConstHorizon`] gives heap-free
/// storage, [`DynHorizon`] (feature `alloc`) a run-time horizon.
pub trait Horizon: Copy + Debug {
    /// Container of one `E` per stage.
    type Store<E: Clone + Debug>: AsRef<[E]> + AsMut<[E]> + Clone + Debug;
    /// Number of stages `T`.
    fn len(self) -> usize;
    /// `true` when `T == 0`.
    fn is_empty(self) -> bool {
        self.len() == 0
    }
    /// Build the container from `f(t)`, `t = 0..T`.
    fn build<E: Clone + Debug>(self, f: impl FnMut(usize) -> E) -> Self::Store<E>;
}

/// Compile-time horizon `T`; stages are stored in `[E; T]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConstHorizon<const T: usize>;

impl<const T: usize> Horizon for ConstHorizon<T> {
    type Store<E: Clone + Debug> = [E; T];
    fn len(self) -> usize {
        T
    }
    fn build<E: Clone + Debug>(self, f: impl FnMut(usize) -> E) -> [E; T] {
        core::array::from_fn(f)
    }
}

/// Run-time horizon; stages are stored in a `Vec<E>`.
#[cfg(feature = "alloc")]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DynHorizon(pub usize);

#[cfg(feature = "alloc")]
impl Horizon for DynHorizon {
    type Store<E: Clone + Debug> = alloc::vec::Vec<E>;
    fn len(self) -> usize {
        self.0
    }
    fn build<E: Clone + Debug>(self, f: impl FnMut(usize) -> E) -> alloc::vec::Vec<E> {
        (0..self.0).map(f).collect()
    }
}
