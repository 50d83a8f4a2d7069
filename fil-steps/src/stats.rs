//! Small statistics: the errors of steering against labels (MAE, RMSE), Wilson score intervals,
//! the per-model × weather summary of evaluations, and paired comparisons of two controllers (McNemar's exact test, Newcombe's interval for a difference of
//! proportions, Fisher's exact test when the drives cannot be paired).

use fil_formats::{ChallengeKind, EvalRow, Role};
use serde::Serialize;
use std::collections::BTreeMap;

/// A proportion with its 95% Wilson score interval and the counts it comes from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rate {
    /// Failures (the numerator).
    pub k: u64,
    /// Trials (the denominator).
    pub n: u64,
    /// k / n (0 when n = 0).
    pub p: f64,
    /// Lower end of the 95% interval.
    pub lo: f64,
    /// Upper end of the 95% interval.
    pub hi: f64,
}

impl Rate {
    /// k failures out of n trials.
    pub fn new(k: u64, n: u64) -> Rate {
        let (lo, hi) = wilson(k, n, Z95);
        Rate {
            k,
            n,
            p: if n == 0 { 0.0 } else { k as f64 / n as f64 },
            lo,
            hi,
        }
    }

    /// "12.0% [5.1, 25.9] (6/50)"
    pub fn cell(&self) -> String {
        if self.n == 0 {
            return "– (0/0)".to_string();
        }
        format!(
            "{:.1}% [{:.1}, {:.1}] ({}/{})",
            100.0 * self.p,
            100.0 * self.lo,
            100.0 * self.hi,
            self.k,
            self.n
        )
    }
}

/// The Wilson score interval for k successes in n trials at normal quantile z.
pub fn wilson(k: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n_f = n as f64;
    let p = k as f64 / n_f;
    let z2 = z * z;
    let denom = 1.0 + z2 / n_f;
    let centre = (p + z2 / (2.0 * n_f)) / denom;
    let half = z * ((p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt()) / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Summary of one model in one weather.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Model id.
    pub model_id: String,
    /// Sensor of the model.
    pub sensor: String,
    /// Role (private, guide, transferred, standard).
    pub role: Role,
    /// Weather of the drives.
    pub weather: String,
    /// Share of obstacles hit.
    pub hit_obstacle: Rate,
    /// Share of turns missed.
    pub miss_turns: Rate,
    /// Share of straight stretches with a mistake.
    pub mistakes_in_straight: Rate,
    /// All failed challenges over all challenges.
    pub error_rate: Rate,
    /// Interventions (resets after a failure) per driven kilometre.
    pub interventions_per_km: f64,
    /// PilotNet-style autonomy: (1 − interventions·6 s / elapsed time)·100.
    pub autonomy_pct: f64,
    /// Kilometres driven.
    pub km: f64,
}

/// Extra figures of one drive that the rows do not hold.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize)]
pub struct DriveTotals {
    /// Resets after failures.
    pub interventions: u64,
    /// Metres driven.
    pub distance_m: f64,
    /// Simulated seconds.
    pub sim_time_s: f64,
}

/// Failed challenges among `rows` of `kind` (all kinds when `None`).
pub fn failure_rate(rows: &[&EvalRow], kind: Option<&str>) -> Rate {
    let sel: Vec<_> = rows
        .iter()
        .filter(|r| kind.is_none_or(|k| r.challenge_kind == k))
        .collect();
    Rate::new(
        sel.iter().filter(|r| !r.passed).count() as u64,
        sel.len() as u64,
    )
}

/// Summarises rows per (model, weather), in sorted order.
pub fn summarise(
    rows: &[EvalRow],
    totals: &BTreeMap<(String, String), DriveTotals>,
) -> Vec<Summary> {
    let mut groups: BTreeMap<(String, String), Vec<&EvalRow>> = BTreeMap::new();
    for r in rows {
        groups
            .entry((r.model_id.clone(), r.weather.clone()))
            .or_default()
            .push(r);
    }
    groups
        .into_iter()
        .map(|((model_id, weather), rs)| {
            let rate = |kind: Option<&str>| failure_rate(&rs, kind);
            let t = totals
                .get(&(model_id.clone(), weather.clone()))
                .cloned()
                .unwrap_or_default();
            let km = t.distance_m / 1000.0;
            Summary {
                sensor: rs[0].sensor.clone(),
                role: rs[0].role,
                hit_obstacle: rate(Some(ChallengeKind::Obstacle.name())),
                miss_turns: rate(Some(ChallengeKind::Turn.name())),
                mistakes_in_straight: rate(Some(ChallengeKind::Straight.name())),
                error_rate: rate(None),
                interventions_per_km: if km > 0.0 {
                    t.interventions as f64 / km
                } else {
                    0.0
                },
                autonomy_pct: if t.sim_time_s > 0.0 {
                    (100.0 * (1.0 - t.interventions as f64 * 6.0 / t.sim_time_s)).max(0.0)
                } else {
                    0.0
                },
                km,
                model_id,
                weather,
            }
        })
        .collect()
}

/// The 0.975 quantile of the standard normal distribution (two-sided 95%).
pub const Z95: f64 = 1.959_963_984_540_054;

/// `ln(i!)` for `i` in `0..=n`, summed term by term (exact enough for the few thousand trials of a
/// report: the error is a few ulps of the largest value).
fn ln_factorials(n: u64) -> Vec<f64> {
    let mut out = Vec::with_capacity(n as usize + 1);
    let mut acc = 0.0f64;
    out.push(0.0);
    for i in 1..=n {
        acc += (i as f64).ln();
        out.push(acc);
    }
    out
}

/// `ln(Σ exp(x))` over `xs`, without overflow or underflow (−∞ for an empty slice).
fn log_sum_exp(xs: &[f64]) -> f64 {
    let m = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + xs.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// McNemar's exact test: the two-sided binomial test of `b` against `c` discordant pairs,
/// `p = min(1, 2 Σ_{i ≤ min(b,c)} C(b+c, i) / 2^(b+c))`, computed in log space so that `b + c` in the
/// many thousands stays finite and accurate. `b + c = 0` gives 1.
pub fn mcnemar_exact(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let lf = ln_factorials(n);
    let ln_half_n = n as f64 * std::f64::consts::LN_2;
    let terms: Vec<f64> = (0..=b.min(c))
        .map(|i| lf[n as usize] - lf[i as usize] - lf[(n - i) as usize] - ln_half_n)
        .collect();
    (std::f64::consts::LN_2 + log_sum_exp(&terms))
        .exp()
        .min(1.0)
}

/// Fisher's exact test, two-sided, for `k1` failures in `n1` trials against `k2` in `n2`: the sum of the
/// hypergeometric probabilities of all tables with the same margins that are no more likely than the
/// observed one (relative tolerance 1e-7, as R's `fisher.test`). Used when drives cannot be paired.
pub fn fisher_exact(k1: u64, n1: u64, k2: u64, n2: u64) -> f64 {
    let (n, k) = (n1 + n2, k1 + k2);
    if n1 == 0 || n2 == 0 || k == 0 || k == n {
        return 1.0;
    }
    let lf = ln_factorials(n);
    let ln_c = |a: u64, b: u64| lf[a as usize] - lf[b as usize] - lf[(a - b) as usize];
    let ln_p = |x: u64| ln_c(k, x) + ln_c(n - k, n1 - x) - ln_c(n, n1);
    let observed = ln_p(k1);
    let lo = k.saturating_sub(n2);
    let hi = k.min(n1);
    let terms: Vec<f64> = (lo..=hi)
        .map(ln_p)
        .filter(|&l| l <= observed + 1e-7)
        .collect();
    log_sum_exp(&terms).exp().min(1.0)
}

/// Outcomes of paired drives of two controllers on the same challenges.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PairCounts {
    /// Both failed.
    pub both: u64,
    /// Only the first controller failed (McNemar's b).
    pub first_only: u64,
    /// Only the second controller failed (McNemar's c).
    pub second_only: u64,
    /// Both passed.
    pub neither: u64,
}

impl PairCounts {
    /// Number of pairs.
    pub fn n(&self) -> u64 {
        self.both + self.first_only + self.second_only + self.neither
    }

    /// Counts one pair, given whether each controller failed.
    pub fn add(&mut self, first_failed: bool, second_failed: bool) {
        match (first_failed, second_failed) {
            (true, true) => self.both += 1,
            (true, false) => self.first_only += 1,
            (false, true) => self.second_only += 1,
            (false, false) => self.neither += 1,
        }
    }

    /// The phi correlation of the two controllers' failures (0 when a margin is empty).
    pub fn phi(&self) -> f64 {
        let (a, b, c, d) = (
            self.both as f64,
            self.first_only as f64,
            self.second_only as f64,
            self.neither as f64,
        );
        let den = ((a + b) * (c + d) * (a + c) * (b + d)).sqrt();
        if den > 0.0 {
            (a * d - b * c) / den
        } else {
            0.0
        }
    }
}

/// Newcombe's hybrid score interval for the difference `first.p − second.p` of two proportions, built from
/// their Wilson intervals: with `phi = 0` his method 10 for independent proportions (Newcombe 1998, Stat.
/// Med. 17:873), with the phi correlation of paired outcomes his method 10 for paired data (Newcombe
/// 1998, Stat. Med. 17:2635).
pub fn newcombe_difference(first: &Rate, second: &Rate, phi: f64) -> (f64, f64) {
    let d = first.p - second.p;
    let (p1, l1, u1) = (first.p, first.lo, first.hi);
    let (p2, l2, u2) = (second.p, second.lo, second.hi);
    let lower =
        ((p1 - l1).powi(2) - 2.0 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2).powi(2)).max(0.0);
    let upper =
        ((u1 - p1).powi(2) - 2.0 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2).powi(2)).max(0.0);
    ((d - lower.sqrt()).max(-1.0), (d + upper.sqrt()).min(1.0))
}

/// What the data say about a claimed direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Verdict {
    /// The difference goes the claimed way and p < 0.05.
    Holds,
    /// The difference goes the other way and p < 0.05.
    Reversed,
    /// p ≥ 0.05 (or no difference at all).
    NotShown,
}

impl Verdict {
    /// The verdict for the difference `first − second` of failure rates when the claim is that the first
    /// controller fails less (a negative difference), at test p-value `p`.
    pub fn of(difference: f64, p: f64) -> Verdict {
        if p < 0.05 && difference < 0.0 {
            Verdict::Holds
        } else if p < 0.05 && difference > 0.0 {
            Verdict::Reversed
        } else {
            Verdict::NotShown
        }
    }

    /// "holds", "reversed" or "not shown".
    pub fn label(&self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::Reversed => "reversed",
            Verdict::NotShown => "not shown",
        }
    }
}

/// How the two controllers' rows were matched.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub enum Pairing {
    /// On the challenge (style, world seed, weather, lap, challenge kind and id): one model per side.
    ByChallenge,
    /// On the challenge and the training-seed suffix of the model ids (`…_s3`): several models per side.
    ByChallengeAndSeed,
    /// Not paired, with the reason; the test is Fisher's and the interval the independent one.
    Unpaired(String),
}

/// The training-seed suffix of a model id: the digits after its last `_s` (`local_rgb_s2` → `2`).
pub fn seed_suffix(model_id: &str) -> Option<&str> {
    let (_, s) = model_id.rsplit_once("_s")?;
    (!s.is_empty() && s.bytes().all(|b| b.is_ascii_digit())).then_some(s)
}

/// The challenge a row judged: same style, world seed, weather, lap, challenge kind and id.
type ChallengeKey<'a> = (&'a str, u64, &'a str, u32, &'a str, u32);

fn challenge_key(r: &EvalRow) -> ChallengeKey<'_> {
    (
        &r.style,
        r.seed,
        &r.weather,
        r.lap,
        &r.challenge_kind,
        r.challenge_id,
    )
}

/// The challenge and the training-seed suffix of the row's model (empty when it has none).
fn seeded_key(r: &EvalRow) -> (ChallengeKey<'_>, &str) {
    (challenge_key(r), seed_suffix(&r.model_id).unwrap_or(""))
}

/// Outcome (failed?) per key, or `None` when a key occurs twice on one side.
fn index<'a, K: Ord>(
    rows: &[&'a EvalRow],
    key: impl Fn(&'a EvalRow) -> K,
) -> Option<BTreeMap<K, bool>> {
    let mut m = BTreeMap::new();
    for r in rows {
        if m.insert(key(r), !r.passed).is_some() {
            return None;
        }
    }
    Some(m)
}

/// Matches the rows of two controllers challenge by challenge. Several models per side (training seeds)
/// are matched by the seed suffix of their ids. Returns how, the counts of the matched pairs, and how many
/// rows found no partner; `Unpaired` when a challenge occurs twice on a side with no seed suffix to tell
/// the models apart, or when no challenge is shared.
pub fn pair(first: &[&EvalRow], second: &[&EvalRow]) -> (Pairing, PairCounts, u64) {
    fn count<K: Ord>(a: &BTreeMap<K, bool>, b: &BTreeMap<K, bool>) -> (PairCounts, u64) {
        let mut pc = PairCounts::default();
        for (k, &fa) in a {
            if let Some(&fb) = b.get(k) {
                pc.add(fa, fb);
            }
        }
        let unmatched = (a.len() + b.len()) as u64 - 2 * pc.n();
        (pc, unmatched)
    }
    let (pairing, (pc, unmatched)) =
        match (index(first, challenge_key), index(second, challenge_key)) {
            (Some(a), Some(b)) => (Pairing::ByChallenge, count(&a, &b)),
            _ => {
                let suffixed = first
                    .iter()
                    .chain(second)
                    .all(|r| seed_suffix(&r.model_id).is_some());

                match (
                    suffixed,
                    index(first, seeded_key),
                    index(second, seeded_key),
                ) {
                    (true, Some(a), Some(b)) => (Pairing::ByChallengeAndSeed, count(&a, &b)),
                    _ => return (
                        Pairing::Unpaired(
                            "several models per controller without matching `_sN` seed suffixes"
                                .to_string(),
                        ),
                        PairCounts::default(),
                        (first.len() + second.len()) as u64,
                    ),
                }
            }
        };
    if pc.n() == 0 {
        return (
            Pairing::Unpaired("no challenge driven by both".to_string()),
            pc,
            unmatched,
        );
    }
    (pairing, pc, unmatched)
}

/// Failure rates of two controllers compared: the claim is that the first fails less.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// How the rows were matched.
    pub pairing: Pairing,
    /// Paired outcomes (all zero when unpaired).
    pub pairs: PairCounts,
    /// Rows that found no partner (left out of a paired comparison).
    pub unmatched: u64,
    /// Failure rate of the first controller (on the pairs when paired).
    pub first: Rate,
    /// Failure rate of the second controller (on the pairs when paired).
    pub second: Rate,
    /// `first.p − second.p`.
    pub difference: f64,
    /// 95% interval of the difference (Newcombe: paired or independent).
    pub interval: (f64, f64),
    /// Whether the two 95% Wilson intervals do not overlap.
    pub separate: bool,
    /// McNemar's exact p when paired, Fisher's exact p when not.
    pub p: f64,
    /// The verdict on the claim.
    pub verdict: Verdict,
}

/// Compares the failure rates of two controllers on their rows (claim: `first` fails less); `None` when
/// either side has no row.
pub fn compare(first: &[&EvalRow], second: &[&EvalRow]) -> Option<Comparison> {
    if first.is_empty() || second.is_empty() {
        return None;
    }
    let (pairing, pairs, unmatched) = pair(first, second);
    let (r1, r2, phi, p) = if matches!(pairing, Pairing::Unpaired(_)) {
        let (r1, r2) = (failure_rate(first, None), failure_rate(second, None));
        let p = fisher_exact(r1.k, r1.n, r2.k, r2.n);
        (r1, r2, 0.0, p)
    } else {
        let n = pairs.n();
        (
            Rate::new(pairs.both + pairs.first_only, n),
            Rate::new(pairs.both + pairs.second_only, n),
            pairs.phi(),
            mcnemar_exact(pairs.first_only, pairs.second_only),
        )
    };
    let difference = r1.p - r2.p;
    Some(Comparison {
        interval: newcombe_difference(&r1, &r2, phi),
        separate: r1.hi < r2.lo || r2.hi < r1.lo,
        verdict: Verdict::of(difference, p),
        pairing,
        pairs,
        unmatched,
        first: r1,
        second: r2,
        difference,
        p,
    })
}

/// The lowest and highest failure rate of the models among `rows` (grouped by model id), and how many
/// models there are; `None` with fewer than two models.
pub fn seed_spread(rows: &[&EvalRow]) -> Option<(f64, f64, usize)> {
    let mut per: BTreeMap<&str, Vec<&EvalRow>> = BTreeMap::new();
    for r in rows {
        per.entry(&r.model_id).or_default().push(r);
    }
    if per.len() < 2 {
        return None;
    }
    let rates: Vec<f64> = per.values().map(|rs| failure_rate(rs, None).p).collect();
    let lo = rates.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = rates.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((lo, hi, per.len()))
}

/// Mean absolute and root-mean-square error of `pred` against `truth` over the scenes both have.
pub fn errors(pred: impl Iterator<Item = (f32, f32)>) -> (f64, f64, usize) {
    let (mut abs, mut sq, mut n) = (0.0f64, 0.0f64, 0usize);
    for (p, t) in pred {
        let d = f64::from(p - t);
        abs += d.abs();
        sq += d * d;
        n += 1;
    }
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    (abs / n as f64, (sq / n as f64).sqrt(), n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_of_known_pairs() {
        let (mae, rmse, n) = errors([(1.0f32, 0.0f32), (0.0, 1.0)].into_iter());
        assert_eq!(n, 2);
        assert!((mae - 1.0).abs() < 1e-12 && (rmse - 1.0).abs() < 1e-12);
    }

    #[test]
    fn wilson_matches_known_values() {
        // 95% Wilson interval for 6/50: [0.0562, 0.2381] (standard tables).
        let (lo, hi) = wilson(6, 50, 1.959_963_984_540_054);
        assert!((lo - 0.0562).abs() < 5e-4, "{lo}");
        assert!((hi - 0.2381).abs() < 5e-4, "{hi}");
        // 0/10: [0, 0.2775].
        let (lo, hi) = wilson(0, 10, 1.959_963_984_540_054);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.2775).abs() < 5e-4, "{hi}");
        assert_eq!(wilson(0, 0, 1.96), (0.0, 1.0));
    }

    fn row(model: &str, kind: &str, passed: bool) -> EvalRow {
        EvalRow {
            model_id: model.into(),
            sensor: "rgb".into(),
            role: Role::Private,
            style: "town".into(),
            seed: 0,
            weather: "clear".into(),
            lap: 0,
            challenge_kind: kind.into(),
            challenge_id: 0,
            passed,
            failure_reason: (!passed).then(|| "collision".to_string()),
            distance_m: 0.0,
            training_world: false,
            obstacle_kind: None,
            train_rows: None,
        }
    }

    #[test]
    fn summary_counts_add_up() {
        let rows = vec![
            row("a", "obstacle", false),
            row("a", "obstacle", true),
            row("a", "turn", true),
            row("a", "straight", false),
            row("b", "turn", false),
        ];
        let mut totals = BTreeMap::new();
        totals.insert(
            ("a".to_string(), "clear".to_string()),
            DriveTotals {
                interventions: 2,
                distance_m: 500.0,
                sim_time_s: 120.0,
            },
        );
        let s = summarise(&rows, &totals);
        assert_eq!(s.len(), 2);
        let a = &s[0];
        assert_eq!((a.hit_obstacle.k, a.hit_obstacle.n), (1, 2));
        assert_eq!((a.miss_turns.k, a.miss_turns.n), (0, 1));
        assert_eq!((a.mistakes_in_straight.k, a.mistakes_in_straight.n), (1, 1));
        assert_eq!(
            a.error_rate.k,
            a.hit_obstacle.k + a.miss_turns.k + a.mistakes_in_straight.k
        );
        assert_eq!(a.error_rate.n, 4);
        assert!((a.interventions_per_km - 4.0).abs() < 1e-9);
        assert!((a.autonomy_pct - 90.0).abs() < 1e-9);
        assert_eq!(s[1].miss_turns.k, 1);
    }

    #[test]
    fn mcnemar_exact_matches_the_binomial_test() {
        // b = 10, c = 2: 2 (1 + 12 + 66) / 4096.
        assert!((mcnemar_exact(10, 2) - 0.038_574_218_75).abs() < 1e-12);
        assert_eq!(mcnemar_exact(2, 10), mcnemar_exact(10, 2));
        assert_eq!(mcnemar_exact(7, 7), 1.0);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert!((mcnemar_exact(0, 1) - 1.0).abs() < 1e-12);
        // 0 against 6: 2 / 64.
        assert!((mcnemar_exact(0, 6) - 0.031_25).abs() < 1e-12);
        // Thousands of discordant pairs: exact value from integer arithmetic.
        let p = mcnemar_exact(2000, 2150);
        assert!(p.is_finite());
        assert!((p - 0.020_715_456_049_267_22).abs() < 1e-9, "{p}");
        // Far past 2^-1074 per term: still a number, and tiny.
        let p = mcnemar_exact(3000, 4000);
        assert!(p.is_finite() && (0.0..1e-20).contains(&p), "{p}");
    }

    #[test]
    fn fisher_exact_matches_known_values() {
        // The lady tasting tea: 3 of 4 against 1 of 4.
        assert!((fisher_exact(3, 4, 1, 4) - 0.485_714_285_714).abs() < 1e-9);
        assert!((fisher_exact(7, 12, 2, 15) - 0.036_918_382_913_806).abs() < 1e-9);
        assert!((fisher_exact(30, 40, 10, 40) - 1.487_480_307_108_54e-5).abs() < 1e-12);
        assert_eq!(fisher_exact(0, 10, 0, 10), 1.0);
        assert_eq!(fisher_exact(5, 10, 5, 10), 1.0);
    }

    #[test]
    fn newcombe_interval_matches_published_values() {
        // Newcombe (1998), independent proportions, example (a): 56/70 − 48/80 → [0.0524, 0.3339].
        let (lo, hi) = newcombe_difference(&Rate::new(56, 70), &Rate::new(48, 80), 0.0);
        assert!((lo - 0.0524).abs() < 5e-5, "{lo}");
        assert!((hi - 0.3339).abs() < 5e-5, "{hi}");
        // Paired outcomes that agree often: a narrower interval than the independent one.
        let pc = PairCounts {
            both: 5,
            first_only: 2,
            second_only: 10,
            neither: 23,
        };
        let (r1, r2) = (Rate::new(7, 40), Rate::new(15, 40));
        assert!((pc.phi() - 0.322_776_554_577).abs() < 1e-9);
        let (lo, hi) = newcombe_difference(&r1, &r2, pc.phi());
        assert!((lo + 0.351_153).abs() < 1e-5 && (hi + 0.038_374).abs() < 1e-5);
        let (ulo, uhi) = newcombe_difference(&r1, &r2, 0.0);
        assert!(ulo < lo && uhi > hi);
        // Degenerate margins: phi 0, interval inside [-1, 1].
        let none = PairCounts {
            neither: 10,
            ..PairCounts::default()
        };
        assert_eq!(none.phi(), 0.0);
        let (lo, hi) = newcombe_difference(&Rate::new(10, 10), &Rate::new(0, 10), 0.0);
        assert!((-1.0..=1.0).contains(&lo) && (-1.0..=1.0).contains(&hi) && lo < 1.0);
    }

    #[test]
    fn verdicts_follow_direction_and_significance() {
        assert_eq!(Verdict::of(-0.2, 0.01), Verdict::Holds);
        assert_eq!(Verdict::of(0.2, 0.01), Verdict::Reversed);
        assert_eq!(Verdict::of(-0.2, 0.05), Verdict::NotShown);
        assert_eq!(Verdict::of(0.2, 0.3), Verdict::NotShown);
        assert_eq!(Verdict::of(0.0, 0.0), Verdict::NotShown);
        assert_eq!(Verdict::NotShown.label(), "not shown");
    }

    fn drive(model: &str, seed: u64, id: u32, passed: bool) -> EvalRow {
        EvalRow {
            model_id: model.into(),
            seed,
            challenge_id: id,
            ..row(model, "turn", passed)
        }
    }

    #[test]
    fn seed_suffixes() {
        assert_eq!(seed_suffix("local_rgb_s12"), Some("12"));
        assert_eq!(seed_suffix("local_semantic"), None);
        assert_eq!(seed_suffix("local_rgb_s"), None);
        assert_eq!(seed_suffix("local_rgb_sx1"), None);
    }

    #[test]
    fn pairing_matches_the_same_challenge() {
        // Cloud fails challenge 0 only, local fails 0..=3; challenge 9 is local's alone.
        let cloud: Vec<EvalRow> = (0..6).map(|i| drive("cloud", 1, i, i != 0)).collect();
        let mut local: Vec<EvalRow> = (0..6).rev().map(|i| drive("local", 1, i, i > 3)).collect();
        local.push(drive("local", 1, 9, false));
        let (c, l): (Vec<&EvalRow>, Vec<&EvalRow>) =
            (cloud.iter().collect(), local.iter().collect());
        let (how, pc, unmatched) = pair(&c, &l);
        assert_eq!(how, Pairing::ByChallenge);
        assert_eq!(
            pc,
            PairCounts {
                both: 1,
                first_only: 0,
                second_only: 3,
                neither: 2
            }
        );
        assert_eq!(unmatched, 1);
        let cmp = compare(&c, &l).unwrap();
        assert!((cmp.difference + 0.5).abs() < 1e-12);
        assert_eq!(cmp.p, mcnemar_exact(0, 3));
        assert_eq!(cmp.verdict, Verdict::NotShown);
        // Another world seed is another challenge: nothing in common.
        let elsewhere: Vec<EvalRow> = (0..6).map(|i| drive("cloud", 2, i, true)).collect();
        let e: Vec<&EvalRow> = elsewhere.iter().collect();
        assert!(matches!(pair(&e, &l).0, Pairing::Unpaired(_)));
        assert!(compare(&e, &[]).is_none());
    }

    #[test]
    fn several_models_pair_by_seed_suffix_or_not_at_all() {
        let mut first = Vec::new();
        let mut second = Vec::new();
        for s in 0..2 {
            for i in 0..20 {
                // Seed 0 of both fails everything, seed 1 nothing: a mismatch would show as discordant pairs.
                first.push(drive(&format!("cloud_rgb_s{s}"), 1, i, s == 1));
                second.push(drive(&format!("local_rgb_s{s}"), 1, i, s == 1));
            }
        }
        let (f, g): (Vec<&EvalRow>, Vec<&EvalRow>) =
            (first.iter().collect(), second.iter().collect());
        let (how, pc, unmatched) = pair(&f, &g);
        assert_eq!(how, Pairing::ByChallengeAndSeed);
        assert_eq!((pc.both, pc.neither, pc.n(), unmatched), (20, 20, 40, 0));
        assert_eq!(seed_spread(&f), Some((0.0, 1.0, 2)));
        assert_eq!(seed_spread(&f[..20]), None);
        // Without suffixes the models cannot be told apart: unpaired, Fisher's test on all rows.
        for r in second.iter_mut() {
            r.model_id = r.model_id.replace("_s", "_seed");
        }
        let g: Vec<&EvalRow> = second.iter().collect();
        let cmp = compare(&f, &g).unwrap();
        assert!(matches!(cmp.pairing, Pairing::Unpaired(_)));
        assert_eq!((cmp.first.n, cmp.second.n), (40, 40));
        assert_eq!(cmp.p, fisher_exact(20, 40, 20, 40));
    }

    #[test]
    fn clear_paired_advantage_holds() {
        let first: Vec<EvalRow> = (0..40).map(|i| drive("cloud", 1, i, i >= 4)).collect();
        let second: Vec<EvalRow> = (0..40).map(|i| drive("local", 1, i, i >= 30)).collect();
        let (f, g): (Vec<&EvalRow>, Vec<&EvalRow>) =
            (first.iter().collect(), second.iter().collect());
        let cmp = compare(&f, &g).unwrap();
        assert_eq!((cmp.pairs.first_only, cmp.pairs.second_only), (0, 26));
        assert_eq!(cmp.verdict, Verdict::Holds);
        assert!(cmp.separate && cmp.interval.1 < 0.0);
        let back = compare(&g, &f).unwrap();
        assert_eq!(back.verdict, Verdict::Reversed);
        assert!((back.difference + cmp.difference).abs() < 1e-12);
    }
}
