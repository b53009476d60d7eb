//! Ridge least squares of one axis toward the prior, with per-coefficient excitation,
//! conditioning and sign checks (docs/identification.md, "Fit"). Linear algebra: `faer`.

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use serde::Serialize;

/// What became of one coefficient.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Fitted from the data.
    Fitted,
    /// Fewer excited samples than required: the prior value is kept.
    KeptUnexcited,
    /// Collinear with the others (condition index over the limit): the prior is kept.
    KeptIllConditioned,
    /// The fit gave a value of the wrong sign: the prior is kept.
    KeptNonPhysical,
}

/// One coefficient's column and what the fit needs to know about it.
#[derive(Debug, Clone)]
pub struct Column {
    /// Nominal key (`CLa`, ...).
    pub name: &'static str,
    /// Regressor values, one per row.
    pub z: Vec<f64>,
    /// Prior (effective) value: kept when the coefficient cannot be fitted, and the
    /// value the ridge pulls toward.
    pub prior: f64,
    /// Rows in which the coefficient's signal is excited (docs/identification.md).
    pub excited: usize,
    /// Required sign of the fitted value (+1, -1) or 0 for none.
    pub sign: i8,
}

/// Settings of a fit.
#[derive(Debug, Clone, Copy)]
pub struct FitSettings {
    /// Ridge weight per row on the standardised coefficients.
    pub ridge: f64,
    /// Fewest excited rows for a coefficient to be fitted.
    pub min_excited: usize,
    /// Largest condition index of a fitted coefficient.
    pub max_condition: f64,
}

/// The result for one coefficient.
#[derive(Debug, Clone, Serialize)]
pub struct CoefResult {
    /// Nominal key.
    pub name: String,
    /// Value written (fitted or kept prior).
    pub value: f64,
    /// Prior (effective) value.
    pub prior: f64,
    /// Fitted, or why the prior was kept.
    pub status: Status,
    /// Excited rows.
    pub excited_samples: usize,
    /// `sqrt(G_jj (G^-1)_jj)` of the standardised normal matrix G of the last fit that
    /// held it (1 = orthogonal to the others); `None` when never in a fit.
    pub condition_index: Option<f64>,
    /// Least-squares standard error of a fitted value; `None` when kept.
    pub std_error: Option<f64>,
    /// The rejected value, for a coefficient kept as non-physical.
    pub rejected_value: Option<f64>,
    /// Why, in words, for a kept coefficient.
    pub note: Option<String>,
}

/// The result for one axis.
#[derive(Debug, Clone, Serialize)]
pub struct AxisFit {
    /// Axis name.
    pub axis: String,
    /// Rows.
    pub samples: usize,
    /// Condition number (largest over smallest singular value) of the standardised
    /// regressor matrix of the fitted coefficients; `None` when nothing was fitted.
    pub condition_number: Option<f64>,
    /// In-sample R² of this axis's regression.
    pub r2: f64,
    /// In-sample RMSE of this axis's regression (units of its target).
    pub rmse: f64,
    /// Coefficients in column order.
    pub coefficients: Vec<CoefResult>,
}

/// Why a fit could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// A linear-algebra failure (non-finite input).
    #[error("axis {axis}: {message}")]
    Numeric { axis: String, message: String },
}

fn numeric(axis: &str, message: impl Into<String>) -> FitError {
    FitError::Numeric {
        axis: axis.into(),
        message: message.into(),
    }
}

/// Fits `y ≈ Σ_j z_j θ_j` for the columns that can be fitted; the others keep their prior
/// (subtracted from `y`). Ridge: minimises `|Z'θ' - y|² + ridge·n·|θ' - θ'₀|²` on columns
/// scaled to unit RMS. Drops, one at a time, the coefficient with the largest condition
/// index above the limit, then all coefficients whose fitted sign is wrong, refitting after
/// each drop.
pub fn fit_axis(
    axis: &str,
    y: &[f64],
    cols: &[Column],
    s: &FitSettings,
) -> Result<AxisFit, FitError> {
    let n = y.len();
    let mut status: Vec<Status> = cols
        .iter()
        .map(|c| {
            let rms = (c.z.iter().map(|v| v * v).sum::<f64>() / n.max(1) as f64).sqrt();
            if c.excited < s.min_excited || rms == 0.0 {
                Status::KeptUnexcited
            } else {
                Status::Fitted
            }
        })
        .collect();
    let mut rejected: Vec<Option<f64>> = vec![None; cols.len()];
    let mut cond_index: Vec<Option<f64>> = vec![None; cols.len()];
    loop {
        let active: Vec<usize> = (0..cols.len())
            .filter(|&j| status[j] == Status::Fitted)
            .collect();
        // Target less the kept coefficients.
        let yk: Vec<f64> = (0..n)
            .map(|i| {
                y[i] - (0..cols.len())
                    .filter(|&j| status[j] != Status::Fitted)
                    .map(|j| cols[j].z[i] * cols[j].prior)
                    .sum::<f64>()
            })
            .collect();
        if active.is_empty() {
            return Ok(finish(
                axis,
                y,
                cols,
                &status,
                &[],
                &[],
                None,
                &rejected,
                &cond_index,
                s.min_excited,
                &[],
            ));
        }
        let p = active.len();
        let scale: Vec<f64> = active
            .iter()
            .map(|&j| (cols[j].z.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt())
            .collect();
        let zs = Mat::<f64>::from_fn(n, p, |i, k| cols[active[k]].z[i] / scale[k]);
        // Standardised normal matrix G = Z'^T Z' / n and its inverse's diagonal.
        let g: Mat<f64> = zs.transpose() * &zs * faer::Scale(1.0 / n as f64);
        let llt = g
            .llt(Side::Lower)
            .map_err(|e| numeric(axis, format!("normal matrix not positive definite ({e:?})")))?;
        let ginv = llt.solve(Mat::<f64>::identity(p, p));
        let ci: Vec<f64> = (0..p)
            .map(|k| (g[(k, k)] * ginv[(k, k)]).max(0.0).sqrt())
            .collect();
        for (k, &j) in active.iter().enumerate() {
            cond_index[j] = Some(ci[k]);
        }
        if !ci.iter().all(|v| v.is_finite()) {
            return Err(numeric(
                axis,
                "non-finite condition index (non-finite samples?)",
            ));
        }
        let (kmax, cmax) = ci
            .iter()
            .copied()
            .enumerate()
            .fold((0, 0.0), |acc, (k, v)| if v > acc.1 { (k, v) } else { acc });
        if cmax > s.max_condition {
            status[active[kmax]] = Status::KeptIllConditioned;
            continue;
        }
        // Ridge normal equations (G + ridge I) θ' = Z'^T y / n + ridge θ'0 (G is the
        // standardised normal matrix, well scaled by construction).
        let h = Mat::<f64>::from_fn(p, p, |i, k| g[(i, k)] + if i == k { s.ridge } else { 0.0 });
        let zty = Mat::<f64>::from_fn(p, 1, |k, _| {
            (0..n).map(|i| zs[(i, k)] * yk[i]).sum::<f64>() / n as f64
                + s.ridge * cols[active[k]].prior * scale[k]
        });
        let sol = h
            .llt(Side::Lower)
            .map_err(|e| numeric(axis, format!("ridge matrix not positive definite ({e:?})")))?
            .solve(&zty);
        let theta: Vec<f64> = (0..p).map(|k| sol[(k, 0)] / scale[k]).collect();
        if !theta.iter().all(|v| v.is_finite()) {
            return Err(numeric(axis, "non-finite solution"));
        }
        let sv = zs
            .singular_values()
            .map_err(|e| numeric(axis, format!("SVD failed ({e:?})")))?;
        let cond = sv.first().copied().unwrap_or(0.0) / sv.last().copied().unwrap_or(0.0);
        // Sign checks.
        let mut bad = false;
        for (k, &j) in active.iter().enumerate() {
            let sg = cols[j].sign;
            if sg != 0 && theta[k] * f64::from(sg) <= 0.0 {
                status[j] = Status::KeptNonPhysical;
                rejected[j] = Some(theta[k]);
                bad = true;
            }
        }
        if bad {
            continue;
        }
        // Standard errors: sigma² (Z'^T Z')^-1_kk / scale².
        let resid: Vec<f64> = (0..n)
            .map(|i| yk[i] - (0..p).map(|k| cols[active[k]].z[i] * theta[k]).sum::<f64>())
            .collect();
        let dof = (n as f64 - p as f64).max(1.0);
        let sigma2 = resid.iter().map(|r| r * r).sum::<f64>() / dof;
        let se: Vec<f64> = (0..p)
            .map(|k| (sigma2 * ginv[(k, k)] / n as f64).sqrt() / scale[k])
            .collect();
        return Ok(finish(
            axis,
            y,
            cols,
            &status,
            &theta,
            &active,
            Some(cond),
            &rejected,
            &cond_index,
            s.min_excited,
            &se,
        ));
    }
}

#[allow(clippy::too_many_arguments)]
fn finish(
    axis: &str,
    y: &[f64],
    cols: &[Column],
    status: &[Status],
    theta: &[f64],
    active: &[usize],
    cond: Option<f64>,
    rejected: &[Option<f64>],
    cond_index: &[Option<f64>],
    min_excited: usize,
    se: &[f64],
) -> AxisFit {
    let n = y.len();
    let value = |j: usize| -> f64 {
        match active.iter().position(|&a| a == j) {
            Some(k) => theta[k],
            None => cols[j].prior,
        }
    };
    let values: Vec<f64> = (0..cols.len()).map(value).collect();
    let pred: Vec<f64> = (0..n)
        .map(|i| (0..cols.len()).map(|j| cols[j].z[i] * values[j]).sum())
        .collect();
    let (r2, rmse) = r2_rmse(y, &pred);
    let coefficients = cols
        .iter()
        .enumerate()
        .map(|(j, c)| {
            let k = active.iter().position(|&a| a == j);
            let note = match status[j] {
                Status::Fitted => None,
                Status::KeptUnexcited => Some(format!(
                    "{} excited samples, fewer than the {} required: prior kept",
                    c.excited, min_excited
                )),
                Status::KeptIllConditioned => Some(format!(
                    "condition index {:.3e} above the limit: prior kept",
                    cond_index[j].unwrap_or(f64::NAN)
                )),
                Status::KeptNonPhysical => Some(format!(
                    "fitted value {:.6e} has the wrong sign (must be {}): prior kept",
                    rejected[j].unwrap_or(f64::NAN),
                    if c.sign > 0 { "> 0" } else { "< 0" }
                )),
            };
            CoefResult {
                name: c.name.to_string(),
                value: values[j],
                prior: c.prior,
                status: status[j].clone(),
                excited_samples: c.excited,
                condition_index: cond_index[j],
                std_error: k.and_then(|k| se.get(k).copied()),
                rejected_value: rejected[j],
                note,
            }
        })
        .collect();
    AxisFit {
        axis: axis.to_string(),
        samples: n,
        condition_number: cond,
        r2,
        rmse,
        coefficients,
    }
}

/// `(R², RMSE)` of `pred` against `y`: `R² = 1 - SSE/SST` around the mean of `y`
/// (NaN when `y` is empty; `-inf`/NaN semantics of a constant `y` left to the caller).
pub fn r2_rmse(y: &[f64], pred: &[f64]) -> (f64, f64) {
    let n = y.len() as f64;
    let mean = y.iter().sum::<f64>() / n;
    let sse: f64 = y.iter().zip(pred).map(|(a, b)| (a - b) * (a - b)).sum();
    let sst: f64 = y.iter().map(|a| (a - mean) * (a - mean)).sum();
    (1.0 - sse / sst, (sse / n).sqrt())
}
