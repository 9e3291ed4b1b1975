//! s-rectangular states of the smooth sets (KL, L2, Burg): each action's row gathered once, its
//! response read where the level search asks ([`crate::srect_smooth`]); the rows' minimisers
//! at the allocated budgets come from the sets' own inner problems, as for the other sets.
use super::{Candidates, Sweep};
use crate::model::Ambiguity;
use crate::srect_smooth::{allocate, optimal_policy, Divergence, Response};

/// Per-thread buffers of one state: each action's candidates `(pbar, z)` and constant.
#[derive(Default)]
pub(super) struct SmoothScratch {
    rows: Vec<(Vec<f64>, Vec<f64>, f64)>,
}

impl Sweep<'_, '_> {
    /// The divergence of an s-rectangular KL or L2 model (None for the other sets).
    pub(super) fn smooth_divergence(&self) -> Option<Divergence> {
        match self.model.ambiguity {
            Ambiguity::Kl => Some(Divergence::Kl),
            Ambiguity::L2 => Some(Divergence::L2),
            Ambiguity::Burg => Some(Divergence::Burg),
            _ => None,
        }
    }

    /// The candidates of the rows of state `s` into `scr.rows`, each with its reward and the
    /// state's offset.
    fn smooth_rows(&self, s: usize, scr: &mut SmoothScratch, cand: &mut Candidates) {
        let a_n = self.model.n_actions;
        scr.rows.resize_with(a_n, Default::default);
        for a in 0..a_n {
            let row = s * a_n + a;
            self.gather(self.model.row_view(row), row, 1.0, false, cand);
            let (pbar, z, c) = &mut scr.rows[a];
            pbar.clear();
            pbar.extend_from_slice(&cand.pbar);
            z.clear();
            z.extend_from_slice(&cand.z);
            *c = self.model.reward_sa(self.w, row);
            if !self.offset.is_empty() {
                *c += self.offset[s];
            }
        }
    }

    /// `(T v)(s)` with the state's optimal randomised policy written into `pi`.
    pub(super) fn smooth_state_optimal(
        &self,
        s: usize,
        div: Divergence,
        scr: &mut SmoothScratch,
        cand: &mut Candidates,
        pi: &mut Vec<f64>,
    ) -> f64 {
        self.smooth_rows(s, scr, cand);
        let resp: Vec<Response<'_>> = scr
            .rows
            .iter()
            .map(|(pbar, z, c)| Response::new(div, pbar, z, *c))
            .collect();
        pi.resize(resp.len(), 0.0);
        optimal_policy(&resp, self.model.kappa(s), pi)
    }

    /// Nature's allocation against the policy's row `pi` in state `s` (into `xi`); returns
    /// `(T_pi v)(s)`.
    pub(super) fn smooth_state_allocation(
        &self,
        s: usize,
        div: Divergence,
        pi: &[f64],
        scr: &mut SmoothScratch,
        cand: &mut Candidates,
        xi: &mut Vec<f64>,
    ) -> f64 {
        self.smooth_rows(s, scr, cand);
        let resp: Vec<Response<'_>> = scr
            .rows
            .iter()
            .map(|(pbar, z, c)| Response::new(div, pbar, z, *c))
            .collect();
        xi.resize(resp.len(), 0.0);
        let value = allocate(&resp, pi, self.model.kappa(s), xi);
        // The rows' kernels are read at these budgets: a rounding below 0 would send a row
        // to the nominal path of another set.
        xi.iter_mut().for_each(|x| *x = x.max(0.0));
        value
    }
}
