//! Special functions for the metrics: ln Γ, the regularised incomplete gamma and beta
//! functions, the normal and Student t distribution functions and their quantiles
//! (by bisection on the distribution function, to full double precision).

use std::f64::consts::PI;

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; about 1e-15 relative).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        return (PI / (PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (i, g) in G.iter().enumerate().skip(1) {
        a += g / (x + i as f64);
    }
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised lower incomplete gamma P(a, x).
pub fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let lnpre = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        // Series.
        let mut ap = a;
        let mut del = 1.0 / a;
        let mut sum = del;
        for _ in 0..10_000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        sum * lnpre.exp()
    } else {
        1.0 - gamma_q_cf(a, x, lnpre)
    }
}

/// Q(a, x) by Lentz's continued fraction (x >= a + 1).
fn gamma_q_cf(a: f64, x: f64, lnpre: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut b = x + 1.0 - a;
    let mut c = 1.0 / TINY;
    let mut d = 1.0 / b;
    let mut h = d;
    for i in 1..10_000 {
        let an = -(i as f64) * (i as f64 - a);
        b += 2.0;
        d = an * d + b;
        if d.abs() < TINY {
            d = TINY;
        }
        c = b + an / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-16 {
            break;
        }
    }
    lnpre.exp() * h
}

/// Standard normal distribution function Φ(x).
pub fn normal_cdf(x: f64) -> f64 {
    let p = gamma_p(0.5, 0.5 * x * x);
    if x >= 0.0 {
        0.5 + 0.5 * p
    } else {
        0.5 - 0.5 * p
    }
}

/// Regularised incomplete beta I_x(a, b).
pub fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let lnfront = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        lnfront.exp() * beta_cf(a, b, x) / a
    } else {
        1.0 - lnfront.exp() * beta_cf(b, a, 1.0 - x) / b
    }
}

/// Continued fraction of the incomplete beta (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..10_000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-16 {
            break;
        }
    }
    h
}

/// Student t distribution function with `nu` degrees of freedom.
pub fn t_cdf(t: f64, nu: f64) -> f64 {
    let tail = 0.5 * beta_inc(nu / 2.0, 0.5, nu / (nu + t * t));
    if t >= 0.0 {
        1.0 - tail
    } else {
        tail
    }
}

/// Two-sided p-value of a Student t statistic: `P(|T| >= |t|)` with `nu` degrees of
/// freedom (from the lower tail, so small p-values keep their precision).
pub fn t_two_sided_p(t: f64, nu: f64) -> f64 {
    (2.0 * t_cdf(-t.abs(), nu)).min(1.0)
}

/// Holm's step-down adjustment of p-values (family-wise error), in the input order:
/// sorted ascending, `p_(k)` becomes `max_{j <= k} min(1, (m - j) p_(j))` (j from 0).
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]).then(a.cmp(&b)));
    let mut out = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (j, &i) in order.iter().enumerate() {
        running = running.max(((m - j) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

/// Inverts a continuous increasing distribution function by bracketing then bisection.
fn invert(cdf: impl Fn(f64) -> f64, p: f64) -> f64 {
    let (mut lo, mut hi) = (-1.0, 1.0);
    while cdf(lo) > p {
        lo *= 2.0;
    }
    while cdf(hi) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if cdf(mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Quantile of the Student t distribution: `t_cdf(t_quantile(p, nu), nu) = p`.
/// `p` in (0, 1), `nu` > 0.
pub fn t_quantile(p: f64, nu: f64) -> f64 {
    assert!(
        p > 0.0 && p < 1.0 && nu > 0.0,
        "t_quantile({p}, {nu}) out of domain"
    );
    if p == 0.5 {
        return 0.0;
    }
    // Upper tail by the complementary form for accuracy: solve on |t|.
    if p > 0.5 {
        let q = 2.0 * (1.0 - p); // two-sided tail probability
        invert_tail(q, nu)
    } else {
        -invert_tail(2.0 * p, nu)
    }
}

/// The t > 0 with two-sided tail probability `q = I_{ν/(ν+t²)}(ν/2, 1/2)`.
fn invert_tail(q: f64, nu: f64) -> f64 {
    // tail(t) decreases in t; bisect on -tail to reuse `invert`.
    let f = |t: f64| {
        if t <= 0.0 {
            -1.0
        } else {
            -beta_inc(nu / 2.0, 0.5, nu / (nu + t * t))
        }
    };
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while f(hi) < -q {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if f(mid) < -q {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Standard normal quantile Φ⁻¹(p).
pub fn normal_quantile(p: f64) -> f64 {
    assert!(p > 0.0 && p < 1.0, "normal_quantile({p}) out of domain");
    invert(normal_cdf, p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holm_and_two_sided_p() {
        // Holm by hand: sorted 0.01, 0.02, 0.04 -> 0.03, 0.04, 0.04 (monotone).
        let h = holm(&[0.04, 0.01, 0.02]);
        assert_eq!(h.len(), 3);
        for (a, b) in h.iter().zip([0.04, 0.03, 0.04]) {
            assert!((a - b).abs() < 1e-15, "{h:?}");
        }
        assert_eq!(holm(&[0.6, 0.5]), vec![1.0, 1.0]);
        // 2 * scipy.stats.t.sf(3.5, 7) = 0.009993040881885549; the 97.5 % quantile gives 0.05.
        let want = 0.009993040881885549;
        assert!((t_two_sided_p(3.5, 7.0) - want).abs() < 1e-12 * want);
        assert!((t_two_sided_p(-3.5, 7.0) - want).abs() < 1e-12 * want);
        assert!((t_two_sided_p(t_quantile(0.975, 9.0), 9.0) - 0.05).abs() < 1e-12);
        assert_eq!(t_two_sided_p(0.0, 4.0), 1.0);
    }

    #[test]
    fn t_quantiles_match_tables() {
        // Reference values (R qt / scipy.stats.t.ppf).
        let cases = [
            (0.975, 1.0, 12.706204736174707),
            (0.975, 2.0, 4.302652729749464),
            (0.975, 9.0, 2.2621571627982053),
            (0.975, 30.0, 2.0422724563012373),
            (0.95, 5.0, 2.015048372669157),
            (0.995, 3.0, 5.840909309733351),
            (0.025, 9.0, -2.2621571627982053),
        ];
        for (p, nu, want) in cases {
            let got = t_quantile(p, nu);
            assert!(
                (got - want).abs() < 1e-9 * want.abs(),
                "t({p}, {nu}) = {got}, want {want}"
            );
        }
        assert!((t_quantile(0.975, 9.0) - 2.2621571628).abs() < 1e-10);
    }

    #[test]
    fn normal_quantiles_match_metrics_doc() {
        assert!((normal_quantile(0.95) - 1.6448536269514722).abs() < 1e-12);
        assert!((normal_quantile(0.975) - 1.959963984540054).abs() < 1e-12);
        assert!((normal_cdf(1.0) - 0.8413447460685429).abs() < 1e-14);
        assert!((normal_cdf(-3.0) - 0.0013498980316301).abs() < 1e-15);
    }

    #[test]
    fn ln_gamma_known_values() {
        assert!((ln_gamma(0.5) - PI.sqrt().ln()).abs() < 1e-14);
        assert!((ln_gamma(10.0) - 362880f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(4.5) - 2.453736570842442).abs() < 1e-13);
    }
}
