//! The one runtime dispatch: a kernel is written once, in portable Rust (or beside it in
//! intrinsics with the same operations per lane), and [`simd_fn!`] runs the build for AVX2
//! (AVX2 and FMA where the portable code fuses) on CPUs that have it, the portable build
//! elsewhere. Nothing else in the crate asks the CPU what it has.

/// Whether the CPU has AVX2 (std caches the answer after the first call).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// Whether the CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn has_avx2_fma() -> bool {
    has_avx2() && std::arch::is_x86_feature_detected!("fma")
}

/// Defines `fn $name(args) -> R` that runs `$portable(args)` (an `#[inline(always)]` function)
/// compiled for the features named after `=>` where the CPU has them, and as compiled
/// otherwise:
///
/// - `=> avx2 portable`: the portable code in 256-bit vectors, no fused multiply-add.
/// - `=> avx2_fma portable`: the same with FMA, for code whose `mul_add` fuses in the
///   portable build too (libm's `fma` there: the same bits).
/// - `=> avx2 portable, intrinsics`: `intrinsics(args)` (an `unsafe fn` with
///   `#[target_feature(enable = "avx2")]`, the portable code's operations lane by lane) where
///   the CPU has AVX2.
///
/// Const generics (`<const L: usize>`) pass through.
macro_rules! simd_fn {
    (
        $(#[$m:meta])*
        $vis:vis fn $name:ident $(<$(const $g:ident: $gt:ty),+>)?
            ($($a:ident: $t:ty),* $(,)?) -> $r:ty => avx2 $portable:ident
    ) => {
        $crate::kernels::simd_fn!(@compiled "avx2", has_avx2, $(#[$m])* $vis fn $name
            $(<$(const $g: $gt),+>)? ($($a: $t),*) -> $r => $portable);
    };
    (
        $(#[$m:meta])*
        $vis:vis fn $name:ident $(<$(const $g:ident: $gt:ty),+>)?
            ($($a:ident: $t:ty),* $(,)?) -> $r:ty => avx2_fma $portable:ident
    ) => {
        $crate::kernels::simd_fn!(@compiled "avx2,fma", has_avx2_fma, $(#[$m])* $vis fn $name
            $(<$(const $g: $gt),+>)? ($($a: $t),*) -> $r => $portable);
    };
    (
        $(#[$m:meta])*
        $vis:vis fn $name:ident $(<$(const $g:ident: $gt:ty),+>)?
            ($($a:ident: $t:ty),* $(,)?) -> $r:ty => avx2 $portable:ident, $simd:ident
    ) => {
        $(#[$m])*
        $vis fn $name $(<$(const $g: $gt),+>)? ($($a: $t),*) -> $r {
            #[cfg(target_arch = "x86_64")]
            if $crate::kernels::has_avx2() {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { $simd($($a),*) };
            }
            $portable($($a),*)
        }
    };
    (
        @compiled $features:literal, $has:ident, $(#[$m:meta])*
        $vis:vis fn $name:ident $(<$(const $g:ident: $gt:ty),+>)?
            ($($a:ident: $t:ty),*) -> $r:ty => $portable:ident
    ) => {
        $(#[$m])*
        $vis fn $name $(<$(const $g: $gt),+>)? ($($a: $t),*) -> $r {
            #[cfg(target_arch = "x86_64")]
            if $crate::kernels::$has() {
                #[target_feature(enable = $features)]
                unsafe fn simd $(<$(const $g: $gt),+>)? ($($a: $t),*) -> $r {
                    $portable($($a),*)
                }
                // SAFETY: the CPU supports the features, checked just above.
                return unsafe { simd($($a),*) };
            }
            $portable($($a),*)
        }
    };
}
pub(crate) use simd_fn;
