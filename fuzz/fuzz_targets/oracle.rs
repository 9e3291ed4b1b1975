//! Fuzzes `rcmdp_core::oracle::worst_case_l1`, the exact L1 worst case of one row.
//!
//! Invalid budgets (NaN, negative, infinite) must give `Err`; valid inputs must give `Ok`
//! with a feasible minimiser whose value is no worse than the nominal one.
#![no_main]
use libfuzzer_sys::arbitrary::{Result, Unstructured};
use libfuzzer_sys::fuzz_target;
use rcmdp_core::oracle::worst_case_l1;

/// A uniform draw in `[lo, hi]` from 32 bits.
fn uniform(u: &mut Unstructured, lo: f64, hi: f64) -> Result<f64> {
    let x = u.arbitrary::<u32>()? as f64 / u32::MAX as f64;
    Ok(lo + (hi - lo) * x)
}

/// A nonnegative weight: exact zeros, tiny, subnormal, ordinary and large values.
fn weight(u: &mut Unstructured) -> Result<f64> {
    Ok(match u.int_in_range(0u8..=9)? {
        0 | 1 => 0.0,
        2 => 1e-300,
        3 => f64::from_bits(1), // smallest subnormal
        4 => 1.0,
        5 => 1e300,
        6 => u.int_in_range(0u8..=3)? as f64,
        _ => uniform(u, 0.0, 1.0)?,
    })
}

/// A finite value of z: huge and tiny magnitudes, ties (small integers), raw bit patterns.
fn z_value(u: &mut Unstructured) -> Result<f64> {
    Ok(match u.int_in_range(0u8..=11)? {
        0 => 0.0,
        1 => -0.0,
        2 => 1e300,
        3 => -1e300,
        4 => 1e-300,
        5 => -f64::from_bits(1),
        6 | 7 => u.int_in_range(-2i8..=2)? as f64,
        8 => {
            // Raw bits, clamped to |x| <= 1e300 so that a sum of 16 products stays finite.
            let x = f64::from_bits(u.arbitrary::<u64>()?);
            if x.is_finite() {
                x.clamp(-1e300, 1e300)
            } else {
                1.0
            }
        }
        _ => uniform(u, -10.0, 10.0)?,
    })
}

/// The budget; `true` when it is valid (finite and >= 0).
fn psi_value(u: &mut Unstructured) -> Result<(f64, bool)> {
    let psi = match u.int_in_range(0u8..=15)? {
        0 => 0.0,
        1 => -0.0,
        2 => 1e-300,
        3 => f64::from_bits(1),
        4 => 2.0,
        5 => 2.0 + uniform(u, 0.0, 10.0)?,
        6 => 1e300,
        7 => f64::NAN,
        8 => -uniform(u, 1e-12, 3.0)?,
        9 => f64::INFINITY,
        10 => f64::NEG_INFINITY,
        _ => uniform(u, 0.0, 2.5)?,
    };
    Ok((psi, psi.is_finite() && psi >= 0.0))
}

fn run(u: &mut Unstructured) -> Result<()> {
    let n = u.int_in_range(1usize..=16)?;
    let mut w = Vec::with_capacity(n);
    for _ in 0..n {
        w.push(weight(u)?);
    }
    let total: f64 = w.iter().sum();
    let pbar: Vec<f64> = if total > 0.0 && total.is_finite() {
        w.iter().map(|x| x / total).collect()
    } else {
        let mut p = vec![0.0; n];
        p[u.int_in_range(0..=n - 1)?] = 1.0;
        p
    };
    let mut z = Vec::with_capacity(n);
    for _ in 0..n {
        z.push(z_value(u)?);
    }
    let (psi, psi_ok) = psi_value(u)?;
    // Mask: none, a valid one (contains the support of pbar), or an arbitrary one.
    let mask_kind = u.int_in_range(0u8..=3)?;
    let mask: Option<Vec<bool>> = match mask_kind {
        0 | 1 => None,
        _ => {
            let mut m = Vec::with_capacity(n);
            for j in 0..n {
                let b = u.arbitrary::<bool>()?;
                m.push(if mask_kind == 2 { b || pbar[j] > 0.0 } else { b });
            }
            Some(m)
        }
    };
    let mask_ok = mask
        .as_ref()
        .is_none_or(|m| (0..n).all(|j| m[j] || pbar[j] == 0.0));
    let pbar_sum: f64 = pbar.iter().sum();
    let pbar_ok = (pbar_sum - 1.0).abs() <= 1e-9;

    let res = worst_case_l1(&pbar, &z, psi, mask.as_deref());
    if !psi_ok {
        assert!(res.is_err(), "psi = {psi} must be rejected, got {res:?}");
        return Ok(());
    }
    if !mask_ok {
        assert!(res.is_err(), "mask {mask:?} excludes mass of pbar {pbar:?}");
        return Ok(());
    }
    let (p, value) = match res {
        Ok(x) => x,
        Err(e) if !pbar_ok => {
            let _ = e;
            return Ok(());
        }
        Err(e) => panic!("valid input rejected: {e}; pbar={pbar:?} z={z:?} psi={psi} mask={mask:?}"),
    };
    let ctx = || format!("pbar={pbar:?} z={z:?} psi={psi} mask={mask:?} -> p={p:?} value={value}");
    assert_eq!(p.len(), n, "{}", ctx());
    assert!(p.iter().all(|&x| x >= -1e-12), "negative entry: {}", ctx());
    let sum: f64 = p.iter().sum();
    assert!((sum - 1.0).abs() <= 1e-9, "sum {sum}: {}", ctx());
    let l1: f64 = p.iter().zip(&pbar).map(|(a, b)| (a - b).abs()).sum();
    assert!(l1 <= psi + 1e-9, "||p - pbar||_1 = {l1} > psi: {}", ctx());
    if let Some(m) = &mask {
        assert!(
            (0..n).all(|j| m[j] || p[j] == 0.0),
            "mass off the mask: {}",
            ctx()
        );
    }
    let nominal: f64 = pbar.iter().zip(&z).map(|(a, b)| a * b).sum();
    let zmax = z.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(
        value <= nominal + 1e-9 * (1.0 + zmax),
        "value {value} > nominal {nominal}: {}",
        ctx()
    );
    // The reported value is p . z.
    let pz: f64 = p.iter().zip(&z).map(|(a, b)| a * b).sum();
    assert!(
        (pz - value).abs() <= 1e-9 * (1.0 + zmax),
        "value {value} != p . z = {pz}: {}",
        ctx()
    );
    Ok(())
}

fuzz_target!(|data: &[u8]| {
    let mut u = Unstructured::new(data);
    let _ = run(&mut u);
});
