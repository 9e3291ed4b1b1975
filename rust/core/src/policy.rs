//! Policies as the core reads them: one action per state, or a distribution per state.
use crate::error::{Error, Result};

/// A policy: one action per state, or a distribution over actions per state.
#[derive(Clone, Copy, Debug)]
pub enum Policy<'a> {
    Deterministic(&'a [u32]),
    /// `(S, A)`, row-major; every row a distribution.
    Randomized(&'a [f64]),
}

impl Policy<'_> {
    pub fn validate(&self, n_states: usize, n_actions: usize) -> Result<()> {
        match *self {
            Policy::Deterministic(a) => {
                if a.len() != n_states {
                    return Err(Error::invalid(
                        "policy",
                        format!(
                            "expected {n_states} actions (one per state), got {}",
                            a.len()
                        ),
                    ));
                }
                if let Some(s) = a.iter().position(|&x| x as usize >= n_actions) {
                    return Err(Error::invalid(
                        "policy",
                        format!("state {s}: action {} is not in 0..{n_actions}", a[s]),
                    ));
                }
            }
            Policy::Randomized(pi) => {
                if pi.len() != n_states * n_actions {
                    return Err(Error::invalid(
                        "policy",
                        format!("expected shape ({n_states}, {n_actions})"),
                    ));
                }
                for (s, row) in pi.chunks_exact(n_actions).enumerate() {
                    crate::validate::check_distribution("policy", row).map_err(|e| match e {
                        Error::InvalidArgument { msg, .. } => {
                            Error::invalid("policy", format!("state {s}: {msg}"))
                        }
                        other => other,
                    })?;
                }
            }
        }
        Ok(())
    }

    /// Calls `f(a, weight)` for the actions the policy plays in `s`.
    #[inline]
    pub fn for_actions(&self, s: usize, n_actions: usize, mut f: impl FnMut(usize, f64)) {
        match *self {
            Policy::Deterministic(a) => f(a[s] as usize, 1.0),
            Policy::Randomized(pi) => {
                for (a, &w) in pi[s * n_actions..(s + 1) * n_actions].iter().enumerate() {
                    if w > 0.0 {
                        f(a, w);
                    }
                }
            }
        }
    }
}

/// The first maximiser of each row of `q` (`n_actions` entries a row): the greedy
/// deterministic policy, ties to the lowest action.
pub fn first_maximisers(q: &[f64], n_actions: usize) -> Vec<u32> {
    q.chunks_exact(n_actions)
        .map(|row| {
            let mut best = 0;
            for (a, &x) in row.iter().enumerate() {
                if x > row[best] {
                    best = a;
                }
            }
            best as u32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_maximisers_take_the_lowest_of_equal_actions() {
        assert_eq!(
            first_maximisers(&[1.0, 3.0, 3.0, 0.0, -1.0, -2.0], 3),
            vec![1, 0]
        );
        assert_eq!(first_maximisers(&[2.0, 2.0], 1), vec![0, 0]);
        assert_eq!(first_maximisers(&[-1.0, 5.0, 5.0, 7.0], 4), vec![3]);
    }
}
