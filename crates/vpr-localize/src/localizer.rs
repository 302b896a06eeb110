//! Localising one query image against a [`Database`]: the paper's online path (describe with
//! the base, its top-1, the classifier's choice, describe with the chosen technique only, fuse
//! the two) and, for comparison, a static pair and brute-force fusion of every technique.
//!
//! Fusion is MPF over every reference, or ([`Localizer::with_fusion`]) over the base's shortlist
//! of K references (`vpr_fusion::shortlist`): the other techniques then score only those and a
//! sample of the map. The shortlist is the base's exact top K (it scores every reference), or
//! an index's K nearest ([`Localizer::with_index`], an approximate index such as usearch's
//! HNSW), scored again exactly by the base, so the base need not score every reference either.

use std::time::Instant;

use image::DynamicImage;
use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis};
use serde::Serialize;
use vpr_descriptors::{Technique, describe_together, share_a_pass};
use vpr_fusion::shortlist::{Fusion, RowRange, fuse_shortlist_sampled, range_sample};
use vpr_fusion::{argmax, fuse_row_into, top_k};
use vpr_index::RefIndex;

use crate::database::Database;
use crate::{LocalizeError, Result};

/// A reference and its (fused) score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Match {
    /// The reference's index in the database.
    pub ref_idx: usize,
    /// Its score: the sum of the techniques' min–max normalised similarities.
    pub score: f32,
}

/// Milliseconds spent in each step of one localisation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// Describing the query with the base (and the features technique, when it differs, and
    /// the candidates one pass of the base's network describes too).
    pub describe_base_ms: f64,
    /// Scoring it against the base's references and taking its top-1.
    pub match_base_ms: f64,
    /// The difference features and the classifier's forward pass.
    pub classify_ms: f64,
    /// Describing the query with the other techniques run (the chosen one; every candidate
    /// for brute force).
    pub describe_others_ms: f64,
    /// Scoring against their references.
    pub match_others_ms: f64,
    /// Fusion and the top-K.
    pub fuse_ms: f64,
}

impl StepTimes {
    /// Every step together.
    pub fn total_ms(&self) -> f64 {
        self.describe_base_ms
            + self.match_base_ms
            + self.classify_ms
            + self.describe_others_ms
            + self.match_others_ms
            + self.fuse_ms
    }
}

/// The outcome of one localisation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Localization {
    /// The candidate fused with the base (none for brute force).
    pub chosen: Option<String>,
    /// The best references, best first.
    pub top: Vec<Match>,
    /// With shortlist fusion, whether the certificate proves the top-1 is the one MPF over
    /// every reference would give; absent with MPF.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub certified: Option<bool>,
    /// Where the time went.
    pub times: StepTimes,
}

/// Milliseconds since `start`, restarting it.
fn lap(start: &mut Instant) -> f64 {
    let now = Instant::now();
    let ms = now.duration_since(*start).as_secs_f64() * 1e3;
    *start = now;
    ms
}

/// The fingerprint an index of a database's references of one technique carries: the
/// technique's and the sha256 of the references file it was built from, so that an index of
/// another map of the same size is refused too.
pub fn index_fingerprint(record: &crate::database::TechniqueRecord) -> serde_json::Value {
    serde_json::json!({ "technique": record.fingerprint, "references_sha256": record.sha256 })
}

/// The least and greatest of `scores`; `None` if one is not finite.
fn finite_range(scores: ArrayView1<'_, f32>) -> Option<(f32, f32)> {
    scores
        .iter()
        .try_fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
            s.is_finite().then(|| (lo.min(s), hi.max(s)))
        })
}

/// Whether binding compares each technique's fingerprint with the database's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fingerprints {
    Check,
    CheckedBefore,
}

/// The techniques of a database, ready to localise queries.
pub struct Localizer<'a> {
    db: &'a Database,
    base: &'a dyn Technique,
    /// `None` when the features technique is the base.
    features: Option<&'a dyn Technique>,
    candidates: Vec<&'a dyn Technique>,
    /// The candidates one pass of the base's network describes too (their indices).
    with_base: Vec<usize>,
    /// MPF over every reference or over the base's shortlist.
    fusion: Fusion,
    /// Where the shortlist comes from when not from the base's exact scores of every reference.
    index: Option<&'a dyn RefIndex>,
}

/// The base's step of one localisation.
struct BaseStep {
    /// The query's features row (the base's when it is the features technique).
    features: Vec<f32>,
    /// Its similarities to every reference, or to those of `shortlist`, in its order.
    similarities: Array1<f32>,
    /// The references an index shortlisted, best first by the base's exact scores, and the
    /// least and greatest of its scores there and at `range_sample`'s references (what it is
    /// normalised by); `None` when the base scored every reference.
    shortlist: Option<(Vec<usize>, (f32, f32))>,
    /// Its top-1 reference.
    top1: usize,
    /// Rows of the candidates the base's pass described too, by candidate index.
    shared: Vec<(usize, Vec<f32>)>,
}

impl<'a> Localizer<'a> {
    /// Binds techniques to a database. `lookup(name)` gives the technique of that name; each
    /// must have the fingerprint and descriptor length the database was built with.
    pub fn new(
        db: &'a Database,
        lookup: impl Fn(&str) -> Option<&'a dyn Technique>,
    ) -> Result<Self> {
        Self::bind(db, lookup, Fingerprints::Check)
    }

    /// [`Localizer::new`] for techniques whose fingerprints an earlier `new` of the same
    /// techniques and database checked: a fingerprint takes a checksum of learned state (a
    /// whitening of 16,384 × 4,096 values among them), so a caller that must bind again for
    /// each query (the Python module's `Localizer`, which cannot keep a value borrowing what
    /// it owns) checks once. Names and descriptor lengths are still checked.
    pub fn new_checked_before(
        db: &'a Database,
        lookup: impl Fn(&str) -> Option<&'a dyn Technique>,
    ) -> Result<Self> {
        Self::bind(db, lookup, Fingerprints::CheckedBefore)
    }

    /// [`Localizer::new`], comparing the fingerprints or not.
    fn bind(
        db: &'a Database,
        lookup: impl Fn(&str) -> Option<&'a dyn Technique>,
        fingerprints: Fingerprints,
    ) -> Result<Self> {
        let bind = |name: &str| -> Result<&'a dyn Technique> {
            let technique = lookup(name).ok_or_else(|| LocalizeError::Technique {
                technique: name.to_owned(),
                reason: "not given".into(),
            })?;
            let record = db.record(name).ok_or_else(|| LocalizeError::Technique {
                technique: name.to_owned(),
                reason: format!("has no references in the database {}", db.dir.display()),
            })?;
            if fingerprints == Fingerprints::Check && technique.fingerprint() != record.fingerprint
            {
                return Err(LocalizeError::Technique {
                    technique: name.to_owned(),
                    reason: format!(
                        "its parameters or code differ from those the database {} was built with: rebuild it",
                        db.dir.display()
                    ),
                });
            }
            if technique.dim() != record.dim {
                return Err(LocalizeError::Technique {
                    technique: name.to_owned(),
                    reason: format!(
                        "describes {} values but the database holds {}",
                        technique.dim(),
                        record.dim
                    ),
                });
            }
            Ok(technique)
        };
        let index = &db.index;
        let base = bind(&index.base)?;
        let features = if index.features == index.base {
            None
        } else {
            Some(bind(&index.features)?)
        };
        let candidates = index
            .candidates
            .iter()
            .map(|c| bind(c))
            .collect::<Result<Vec<_>>>()?;
        let with_base = (0..candidates.len())
            .filter(|&c| share_a_pass(base, candidates[c]))
            .collect();
        Ok(Localizer {
            db,
            base,
            features,
            candidates,
            with_base,
            fusion: Fusion::Mpf,
            index: None,
        })
    }

    /// Fuses as `fusion` says: MPF over every reference (the default) or over the base's
    /// shortlist, whose length also bounds the references reported.
    pub fn with_fusion(mut self, fusion: Fusion) -> Self {
        self.fusion = fusion;
        self
    }

    /// Takes the base's shortlist from `index` (with [`Fusion::Shortlist`] only), which must
    /// hold the database's base references: its fingerprint [`index_fingerprint`]'s (the
    /// technique's and its references file's sha256), as many, of the same length. Its hits are
    /// scored again by the base itself.
    pub fn with_index(mut self, index: &'a dyn RefIndex, path: &std::path::Path) -> Result<Self> {
        if self.fusion.is_mpf() {
            return Err(LocalizeError::IndexWithoutShortlist {
                path: path.to_owned(),
            });
        }
        let name = &self.db.index.base;
        let record = self
            .db
            .record(name)
            .ok_or_else(|| LocalizeError::Technique {
                technique: name.clone(),
                reason: "has no references in the database".into(),
            })?;
        vpr_index::check_fingerprint(index, &index_fingerprint(record), path)?;
        if (index.n_refs(), index.dim()) != (self.db.index.n_refs, record.dim) {
            return Err(LocalizeError::IndexShape {
                path: path.to_owned(),
                found: [index.n_refs(), index.dim()],
                expected: [self.db.index.n_refs, record.dim],
            });
        }
        self.index = Some(index);
        Ok(self)
    }

    /// The database.
    pub fn database(&self) -> &Database {
        self.db
    }

    fn refs(&self, name: &str) -> Result<ArrayView2<'_, f32>> {
        self.db.refs(name).ok_or_else(|| LocalizeError::Technique {
            technique: name.to_owned(),
            reason: "has no references in the database".into(),
        })
    }

    /// One technique's similarities of a query's `row` to every reference, or to `at`'s only.
    fn similarities(
        &self,
        t: &dyn Technique,
        name: &str,
        row: Vec<f32>,
        at: Option<&[usize]>,
    ) -> Result<Array1<f32>> {
        let q =
            Array2::from_shape_vec((1, row.len()), row).map_err(|e| LocalizeError::Technique {
                technique: name.to_owned(),
                reason: e.to_string(),
            })?;
        let refs = self.refs(name)?;
        let s = match at {
            None => t.similarity(q.view(), refs)?,
            Some(at) => t.similarity(q.view(), refs.select(Axis(0), at).view())?,
        };
        Ok(s.row(0).to_owned())
    }

    /// The references the other techniques score for a query: every one (`None`) under MPF,
    /// else the base's shortlist.
    fn fused_refs(&self, base: &BaseStep) -> Option<Vec<usize>> {
        match self.fusion {
            Fusion::Mpf => None,
            Fusion::Shortlist { k } => Some(match &base.shortlist {
                Some((refs, _)) => refs.clone(),
                None => top_k(base.similarities.view(), k),
            }),
        }
    }

    /// The references a technique scores under shortlist fusion: the shortlist `refs`, then the
    /// map's range sample (`vpr_fusion::shortlist::range_sample`), whose scores normalise it.
    fn probed(&self, refs: &[usize]) -> Vec<usize> {
        let listed: std::collections::HashSet<usize> = refs.iter().copied().collect();
        let sample = range_sample(self.db.index.n_refs);
        let more = sample.into_iter().filter(|r| !listed.contains(r));
        refs.iter().copied().chain(more).collect()
    }

    /// The fused top `k` of the base's similarities and `others` (each technique's scores of
    /// [`probed`](Self::probed)`(refs)`, or of every reference when `None`), and under
    /// shortlist fusion the certificate.
    fn fuse(
        &self,
        base: BaseStep,
        refs: Option<&[usize]>,
        others: Vec<Array1<f32>>,
        k: usize,
    ) -> Result<(Vec<Match>, Option<bool>)> {
        let Some(refs) = refs else {
            let mut rows = vec![base.similarities];
            rows.extend(others);
            return Ok((Self::fused_top(&rows, k)?, None));
        };
        // The base's scores of the shortlist, and its row's range where it scored every one.
        let (base_scores, base_range, base_sampled) = match base.shortlist {
            Some((_, sampled)) => (base.similarities, RowRange::Unknown, Some(sampled)),
            None => {
                let (min, max) = base
                    .similarities
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
                        (lo.min(s), hi.max(s))
                    });
                let at: Array1<f32> = refs.iter().map(|&r| base.similarities[r]).collect();
                (at, RowRange::Exact { min, max }, None)
            }
        };
        let mut rows: Vec<ArrayView1<'_, f32>> = vec![base_scores.view()];
        let mut sampled = vec![base_sampled];
        for (t, o) in others.iter().enumerate() {
            rows.push(o.slice(ndarray::s![..refs.len()]));
            sampled.push(Some(
                finite_range(o.view()).ok_or(LocalizeError::NonFinite { technique: t + 1 })?,
            ));
        }
        // The techniques declare no bounds on their scores: the others' ranges are unknown.
        let mut ranges = vec![base_range];
        ranges.resize(rows.len(), RowRange::Unknown);
        let mut fused = Array1::<f32>::zeros(refs.len());
        let exact_top_k = self.index.is_none_or(|i| i.is_exact());
        let best = fuse_shortlist_sampled(
            refs,
            &rows,
            &ranges,
            &sampled,
            self.db.index.n_refs,
            exact_top_k,
            fused.view_mut(),
        )
        .map_err(|technique| LocalizeError::NonFinite { technique })?;
        let mut order: Vec<usize> = (0..refs.len()).collect();
        order.sort_by(|&a, &b| fused[b].total_cmp(&fused[a]).then(refs[a].cmp(&refs[b])));
        let top = order
            .into_iter()
            .take(k)
            .map(|i| Match {
                ref_idx: refs[i],
                score: fused[i],
            })
            .collect();
        Ok((top, best.map(|b| b.certified)))
    }

    /// The fused scores of `rows` and their top `k`.
    fn fused_top(rows: &[Array1<f32>], k: usize) -> Result<Vec<Match>> {
        let n = rows.first().map_or(0, Array1::len);
        let views: Vec<_> = rows.iter().map(|r| r.view()).collect();
        let mut fused = Array1::<f32>::zeros(n);
        fuse_row_into(&views, fused.view_mut())
            .map_err(|technique| LocalizeError::NonFinite { technique })?;
        Ok(top_k(fused.view(), k)
            .into_iter()
            .map(|ref_idx| Match {
                ref_idx,
                score: fused[ref_idx],
            })
            .collect())
    }

    /// The base's description and similarities of `image`, and its top-1 reference. One pass
    /// of the base's network also describes the features technique and the candidates that
    /// read it, so that none of them runs it again.
    fn base_step(
        &self,
        image: &DynamicImage,
        times: &mut StepTimes,
        clock: &mut Instant,
    ) -> Result<BaseStep> {
        let mut techniques = vec![self.base];
        techniques.extend(self.features);
        techniques.extend(self.with_base.iter().map(|&c| self.candidates[c]));
        let mut rows = describe_together(&techniques, image)?.into_iter();
        let base_row = rows.next().ok_or(LocalizeError::Empty)?;
        let features = match self.features {
            None => base_row.clone(),
            Some(_) => rows.next().ok_or(LocalizeError::Empty)?,
        };
        let shared = self.with_base.iter().copied().zip(rows).collect();
        times.describe_base_ms = lap(clock);
        let name = &self.db.index.base;
        let (similarities, shortlist, top1) = match (self.index, self.fusion) {
            (Some(index), Fusion::Shortlist { k }) => {
                let q = ArrayView2::from_shape((1, base_row.len()), &base_row).map_err(|e| {
                    LocalizeError::Technique {
                        technique: name.clone(),
                        reason: e.to_string(),
                    }
                })?;
                let hits = index.search(q, k)?.into_iter().next().unwrap_or_default();
                let found: Vec<usize> = hits.iter().map(|h| h.ref_idx).collect();
                // The base scores the shortlist and an even sample of the map: the sample's
                // lowest score estimates the row's minimum, which normalising over the
                // shortlist alone would overstate (on essex3in1 with HOG, Recall@1 0.067
                // instead of 0.186 at K = 50).
                let probed = self.probed(&found);
                let exact = self.similarities(self.base, name, base_row, Some(&probed))?;
                let (min, max) =
                    finite_range(exact.view()).ok_or(LocalizeError::NonFinite { technique: 0 })?;
                // Best first by the base's own scores, ties to the lower reference.
                let mut order: Vec<usize> = (0..found.len()).collect();
                order.sort_by(|&a, &b| exact[b].total_cmp(&exact[a]).then(found[a].cmp(&found[b])));
                let refs: Vec<usize> = order.iter().map(|&i| found[i]).collect();
                let scores: Array1<f32> = order.iter().map(|&i| exact[i]).collect();
                let top1 = *refs.first().ok_or(LocalizeError::Empty)?;
                (scores, Some((refs, (min, max))), top1)
            }
            _ => {
                let all = self.similarities(self.base, name, base_row, None)?;
                let top1 = argmax(all.view()).ok_or(LocalizeError::Empty)?;
                (all, None, top1)
            }
        };
        times.match_base_ms = lap(clock);
        Ok(BaseStep {
            features,
            similarities,
            shortlist,
            top1,
            shared,
        })
    }

    /// Candidate `c`'s row of `image`: from the base's pass when it described it.
    fn candidate_row(&self, c: usize, image: &DynamicImage, base: &BaseStep) -> Result<Vec<f32>> {
        match base.shared.iter().find(|(i, _)| *i == c) {
            Some((_, row)) => Ok(row.clone()),
            None => Ok(self.candidates[c].describe(image)?),
        }
    }

    /// The paper's online path: the base, the classifier's choice, the chosen technique only,
    /// and the `k` best references of their fusion.
    pub fn localize(&self, image: &DynamicImage, k: usize) -> Result<Localization> {
        let mut times = StepTimes::default();
        let mut clock = Instant::now();
        let base = self.base_step(image, &mut times, &mut clock)?;
        let index = &self.db.index;
        let feature_refs = self.refs(&index.features)?;
        let model = &self.db.classifier;
        let f = model.features(
            ndarray::ArrayView1::from(&base.features),
            feature_refs.row(base.top1),
        )?;
        let chosen = model.choose(model.logits(f.view()).view());
        times.classify_ms = lap(&mut clock);
        let (top, certified, chosen_name) =
            self.pair_steps(image, base, chosen, k, &mut times, &mut clock)?;
        Ok(Localization {
            chosen: Some(chosen_name),
            top,
            certified,
            times,
        })
    }

    /// Describes with candidate `c`, fuses with the base's similarities and takes the top `k`.
    fn pair_steps(
        &self,
        image: &DynamicImage,
        base: BaseStep,
        c: usize,
        k: usize,
        times: &mut StepTimes,
        clock: &mut Instant,
    ) -> Result<(Vec<Match>, Option<bool>, String)> {
        let name = &self.db.index.candidates[c];
        let row = self.candidate_row(c, image, &base)?;
        times.describe_others_ms = lap(clock);
        let refs = self.fused_refs(&base);
        let probed = refs.as_deref().map(|r| self.probed(r));
        let sim = self.similarities(self.candidates[c], name, row, probed.as_deref())?;
        times.match_others_ms = lap(clock);
        let (top, certified) = self.fuse(base, refs.as_deref(), vec![sim], k)?;
        times.fuse_ms = lap(clock);
        Ok((top, certified, name.clone()))
    }

    /// A static pair: the base fused with candidate `c` for every query.
    pub fn static_pair(&self, image: &DynamicImage, c: usize, k: usize) -> Result<Localization> {
        if c >= self.candidates.len() {
            return Err(LocalizeError::Candidate {
                index: c,
                n_candidates: self.candidates.len(),
            });
        }
        let mut times = StepTimes::default();
        let mut clock = Instant::now();
        let base = self.base_step(image, &mut times, &mut clock)?;
        let (top, certified, name) = self.pair_steps(image, base, c, k, &mut times, &mut clock)?;
        Ok(Localization {
            chosen: Some(name),
            top,
            certified,
            times,
        })
    }

    /// Brute force: every technique described and fused; techniques that read one network are
    /// described by one pass of it.
    pub fn brute_force(&self, image: &DynamicImage, k: usize) -> Result<Localization> {
        let mut times = StepTimes::default();
        let mut clock = Instant::now();
        let base = self.base_step(image, &mut times, &mut clock)?;
        let others: Vec<&dyn Technique> = (0..self.candidates.len())
            .filter(|c| !self.with_base.contains(c))
            .map(|c| self.candidates[c])
            .collect();
        let mut described = describe_together(&others, image)?.into_iter();
        let mut rows = Vec::with_capacity(self.candidates.len());
        for c in 0..self.candidates.len() {
            rows.push(match base.shared.iter().find(|(i, _)| *i == c) {
                Some((_, row)) => row.clone(),
                None => described.next().ok_or(LocalizeError::Empty)?,
            });
        }
        times.describe_others_ms = lap(&mut clock);
        let refs = self.fused_refs(&base);
        let probed = refs.as_deref().map(|r| self.probed(r));
        let mut sims = Vec::with_capacity(rows.len());
        for ((technique, name), row) in self
            .candidates
            .iter()
            .zip(&self.db.index.candidates)
            .zip(rows)
        {
            sims.push(self.similarities(*technique, name, row, probed.as_deref())?);
        }
        times.match_others_ms = lap(&mut clock);
        let (top, certified) = self.fuse(base, refs.as_deref(), sims, k)?;
        times.fuse_ms = lap(&mut clock);
        Ok(Localization {
            chosen: None,
            top,
            certified,
            times,
        })
    }
}
