//! Inverse kinematics: fit Λ to target points through a [`JointMap`], with the joint limits
//! enforced or free, and the shape free per frame, fixed, or shared by all frames of one
//! subject (alternating pose and shape steps).
//!
//! Every solve is Levenberg–Marquardt on the analytic Jacobian of [`HandModel`], minimising
//! `Σ_e ‖model_e(Λ) − target_e‖² + w_θ Σ θ² + w_s Σ (shape − prior shape)²` over the free
//! parameters; with limits enforced each step is projected into `[θ_low, θ_up]`. The small
//! priors only decide directions the targets leave open (e.g. the twist of a straight finger).
//! Nothing is allocated per iteration: each thread keeps a [`Workspace`].

use crate::anatomy::ShapeBounds;
use crate::error::{HandError, Result};
use crate::fkine::{HandModel, Jacobian, Joints};
use crate::joint_map::JointMap;
use crate::joints::{Joint, N_JOINTS};
use crate::limits::JointLimits;
use crate::params::{self, HandParams, HandPose, HandShape, N_PARAMS};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rayon::prelude::*;

/// Shortest bone a fit may produce, mm.
pub const MIN_BONE_MM: f64 = 1.0;

/// How the hand shape is treated across frames.
// A settings value made once per fit: its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum ShapeMode {
    /// Each frame gets its own shape (regularised toward the prior shape).
    PerFrame,
    /// All frames of one subject share one shape (alternating pose and shape steps).
    Shared,
    /// A given shape for every frame (e.g. a mean shape: the paper's "fixed hand").
    Fixed(HandShape),
}

/// Settings of a fit.
#[derive(Debug, Clone, PartialEq)]
pub struct IkConfig {
    /// `Some`: angles stay inside these limits. `None`: free.
    pub limits: Option<JointLimits>,
    /// Levenberg–Marquardt iterations per solve.
    pub max_iterations: usize,
    /// w_θ, mm² per rad².
    pub angle_prior: f64,
    /// w_s, mm² per mm², per frame for per-frame shapes and in total for a shared shape.
    pub shape_prior: f64,
    /// Alternations of pose and shape steps for a shared shape.
    pub rounds: usize,
    /// The prior and starting shape; its size is rescaled to the targets first.
    pub prior_shape: HandShape,
    /// `Some`: every fitted shape stays inside these bounds (projected each step). `None`:
    /// bones only at least [`MIN_BONE_MM`].
    pub shape_bounds: Option<ShapeBounds>,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            limits: Some(JointLimits::default()),
            max_iterations: 60,
            angle_prior: 0.05,
            shape_prior: 0.01,
            rounds: 20,
            prior_shape: HandShape::typical_adult(),
            shape_bounds: Some(ShapeBounds::anatomical()),
        }
    }
}

/// The result of fitting many frames.
#[derive(Debug, Clone)]
pub struct FitOutcome {
    pub params: Vec<HandParams>,
    /// Distance of every entry of every frame, mm (`frames × entries`).
    pub residuals_mm: Vec<f64>,
    /// The shared or fixed shape (`None` for per-frame shapes).
    pub shape: Option<HandShape>,
}

/// Per-thread scratch space of the solver.
pub struct Workspace {
    jac: Box<Jacobian>,
    joints: Joints,
    jtj: Vec<f64>,
    a: Vec<f64>,
    g: Vec<f64>,
    delta: Vec<f64>,
    fixed: Vec<bool>,
    rows: Vec<[f64; 3]>,
}

impl Default for Workspace {
    fn default() -> Self {
        Workspace {
            jac: Jacobian::zeros(),
            joints: [Vector3::zeros(); N_JOINTS],
            jtj: vec![0.0; N_PARAMS * N_PARAMS],
            a: vec![0.0; N_PARAMS * N_PARAMS],
            g: vec![0.0; N_PARAMS],
            delta: vec![0.0; N_PARAMS],
            fixed: vec![false; N_PARAMS],
            rows: vec![[0.0; 3]; N_PARAMS],
        }
    }
}

/// A set of free parameters and, per map entry, which of them move it.
#[derive(Debug, Clone)]
struct FreeSet {
    indices: Vec<usize>,
    /// Per entry: (position in `indices`, Λ index) of the parameters the entry depends on.
    entry_cols: Vec<Vec<(usize, usize)>>,
}

/// The Λ indices a joint depends on.
fn joint_support(joint: Joint) -> Vec<usize> {
    let mut s: Vec<usize> = (0..6).collect();
    let finger = match joint.finger() {
        None => {
            let v = params::vector_index(params::WRIST_VECTOR_SLOT);
            s.extend(v..v + 3);
            return s;
        }
        Some(f) => f,
    };
    if let Some(slot) = params::vector_slot(finger) {
        let v = params::vector_index(slot);
        s.extend(v..v + 3);
    }
    let chain = crate::dh::chain(finger, 0.0, 0.0);
    if let Some(k) = finger.chain_joints().iter().position(|&j| j == joint) {
        for n in 0..=chain.joint_rows[k] {
            s.push(params::angle_index(finger, n));
            if let Some(b) = chain.rows[n].bone {
                s.push(params::bone_index(finger, b));
            }
        }
    }
    s
}

impl FreeSet {
    fn new(map: &JointMap, indices: Vec<usize>) -> Self {
        let mut pos = [usize::MAX; N_PARAMS];
        for (p, &i) in indices.iter().enumerate() {
            pos[i] = p;
        }
        let entry_cols = map
            .entries
            .iter()
            .map(|e| {
                let mut support: Vec<usize> = e
                    .model
                    .iter()
                    .flat_map(|&(j, _)| joint_support(j))
                    .collect();
                support.sort_unstable();
                support.dedup();
                support
                    .into_iter()
                    .filter(|&i| pos[i] != usize::MAX)
                    .map(|i| (pos[i], i))
                    .collect()
            })
            .collect();
        FreeSet {
            indices,
            entry_cols,
        }
    }

    fn pose(map: &JointMap) -> Self {
        Self::new(
            map,
            (0..params::N_POSE).map(params::pose_param_index).collect(),
        )
    }

    fn all(map: &JointMap) -> Self {
        Self::new(map, (0..N_PARAMS).collect())
    }

    fn shape(map: &JointMap) -> Self {
        Self::new(map, params::SHAPE.collect())
    }
}

/// The fitter of one dataset map.
pub struct Fitter<'a> {
    pub model: &'a HandModel,
    pub map: &'a JointMap,
    pub config: IkConfig,
    pose_set: FreeSet,
    all_set: FreeSet,
    shape_set: FreeSet,
    init_weights: Vec<f64>,
}

impl<'a> Fitter<'a> {
    pub fn new(model: &'a HandModel, map: &'a JointMap, config: IkConfig) -> Self {
        let init_weights = map
            .entries
            .iter()
            .map(|e| init_weight(e.model[0].0))
            .collect();
        Fitter {
            model,
            map,
            config,
            pose_set: FreeSet::pose(map),
            all_set: FreeSet::all(map),
            shape_set: FreeSet::shape(map),
            init_weights,
        }
    }

    fn entries(&self) -> usize {
        self.map.entries.len()
    }

    /// Model-side points of the entries and their residual cost (without priors).
    fn data_cost(&self, p: &HandParams, targets: &[Vector3<f64>], ws: &mut Workspace) -> f64 {
        self.model.fkine_into(&p.0, &mut ws.joints);
        let mut c = 0.0;
        for (e, t) in self.map.entries.iter().zip(targets) {
            c += (combine(&e.model, &ws.joints) - t).norm_squared();
        }
        c
    }

    fn prior_cost(&self, set: &FreeSet, p: &HandParams, prior_shape: &HandShape, w_s: f64) -> f64 {
        let mut c = 0.0;
        for &i in &set.indices {
            if params::ANGLES.contains(&i) {
                c += self.config.angle_prior * p.0[i] * p.0[i];
            } else if params::SHAPE.contains(&i) {
                let d = p.0[i] - prior_shape.0[i - params::SHAPE.start];
                c += w_s * d * d;
            }
        }
        c
    }

    fn project(&self, i: usize, value: f64) -> f64 {
        if params::ANGLES.contains(&i) {
            match &self.config.limits {
                Some(l) => l.clamp(i - params::ANGLES.start, value),
                None => value,
            }
        } else if params::BONES.contains(&i) {
            value.max(MIN_BONE_MM)
        } else {
            value
        }
    }

    /// Moves the shape of `p` into the anatomical bounds, if the fit has them.
    fn project_shape(&self, p: &mut HandParams) {
        if let Some(b) = &self.config.shape_bounds {
            let mut shape = p.shape();
            b.project(&mut shape);
            p.set_shape(&shape);
        }
    }

    /// Adds one frame's data term to the normal equations of `set`: JᵀJ (n × n, row-major)
    /// into `jtj` and Jᵀr into `g`; `rows` is scratch of at least one row per Λ entry.
    #[allow(clippy::too_many_arguments)]
    fn accumulate(
        &self,
        set: &FreeSet,
        joints: &Joints,
        jac: &Jacobian,
        targets: &[Vector3<f64>],
        jtj: &mut [f64],
        g: &mut [f64],
        rows: &mut [[f64; 3]],
    ) {
        let n = set.indices.len();
        for (e, (entry, t)) in self.map.entries.iter().zip(targets).enumerate() {
            let r = combine(&entry.model, joints) - t;
            let cols = &set.entry_cols[e];
            for (c, &(_, li)) in cols.iter().enumerate() {
                let mut d = Vector3::zeros();
                for &(j, w) in &entry.model {
                    d += jac.0[j.index()][li] * w;
                }
                rows[c] = [d.x, d.y, d.z];
            }
            for (c1, &(p1, _)) in cols.iter().enumerate() {
                let d1 = rows[c1];
                g[p1] += d1[0] * r.x + d1[1] * r.y + d1[2] * r.z;
                for (c2, &(p2, _)) in cols.iter().enumerate().skip(c1) {
                    let d2 = rows[c2];
                    let v = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2];
                    jtj[p1 * n + p2] += v;
                    if p1 != p2 {
                        jtj[p2 * n + p1] += v;
                    }
                }
            }
        }
    }

    /// Levenberg–Marquardt over the parameters of `set`, from `p`; returns the final cost.
    fn solve(
        &self,
        set: &FreeSet,
        p: &mut HandParams,
        targets: &[Vector3<f64>],
        prior_shape: &HandShape,
        w_s: f64,
        ws: &mut Workspace,
    ) -> f64 {
        let n = set.indices.len();
        for &i in &set.indices {
            p.0[i] = self.project(i, p.0[i]);
        }
        let shape_free = set.indices.iter().any(|i| params::SHAPE.contains(i));
        if shape_free {
            self.project_shape(p);
        }
        let mut cost = self.data_cost(p, targets, ws) + self.prior_cost(set, p, prior_shape, w_s);
        let mut mu = 1e-3;
        for _ in 0..self.config.max_iterations {
            // Normal equations JᵀJ and gradient Jᵀr at p.
            self.model
                .fkine_with_jacobian(p, &mut ws.joints, &mut ws.jac);
            ws.jtj[..n * n].fill(0.0);
            ws.g[..n].fill(0.0);
            let Workspace {
                jac,
                joints,
                jtj,
                g,
                rows,
                ..
            } = ws;
            self.accumulate(set, joints, jac, targets, jtj, g, rows);
            for (k, &i) in set.indices.iter().enumerate() {
                if params::ANGLES.contains(&i) {
                    ws.jtj[k * n + k] += self.config.angle_prior;
                    ws.g[k] += self.config.angle_prior * p.0[i];
                } else if params::SHAPE.contains(&i) {
                    ws.jtj[k * n + k] += w_s;
                    ws.g[k] += w_s * (p.0[i] - prior_shape.0[i - params::SHAPE.start]);
                }
            }
            // Active set: an angle at a limit that the gradient pushes outward stays there
            // for this step, so projected steps remain descent steps.
            for (k, &i) in set.indices.iter().enumerate() {
                ws.fixed[k] = match (&self.config.limits, params::ANGLES.contains(&i)) {
                    (Some(l), true) => {
                        let a = i - params::ANGLES.start;
                        (p.0[i] <= l.low_rad[a] + 1e-12 && ws.g[k] > 0.0)
                            || (p.0[i] >= l.up_rad[a] - 1e-12 && ws.g[k] < 0.0)
                    }
                    _ => false,
                };
            }
            // Try steps with growing damping until one lowers the cost.
            let mut improved = false;
            let mut step_max = 0.0f64;
            let mut tries = 0;
            while tries < 12 {
                tries += 1;
                ws.a[..n * n].copy_from_slice(&ws.jtj[..n * n]);
                for k in 0..n {
                    ws.a[k * n + k] += mu * (ws.jtj[k * n + k] + 1e-9);
                }
                for k in 0..n {
                    ws.delta[k] = -ws.g[k];
                }
                for k in 0..n {
                    if ws.fixed[k] {
                        for c in 0..n {
                            ws.a[k * n + c] = 0.0;
                            ws.a[c * n + k] = 0.0;
                        }
                        ws.a[k * n + k] = 1.0;
                        ws.delta[k] = 0.0;
                    }
                }
                if !cholesky_solve(&mut ws.a[..n * n], &mut ws.delta[..n], n) {
                    mu *= 10.0;
                    continue;
                }
                let mut trial = *p;
                step_max = 0.0;
                for (k, &i) in set.indices.iter().enumerate() {
                    trial.0[i] = self.project(i, p.0[i] + ws.delta[k]);
                }
                if shape_free {
                    self.project_shape(&mut trial);
                }
                for &i in &set.indices {
                    step_max = step_max.max((trial.0[i] - p.0[i]).abs());
                }
                let c = self.data_cost(&trial, targets, ws)
                    + self.prior_cost(set, &trial, prior_shape, w_s);
                if c < cost {
                    let gain = cost - c;
                    *p = trial;
                    cost = c;
                    mu = (mu * 0.3).max(1e-9);
                    // Converged once a step gains less than a millionth of the cost.
                    improved = gain > 1e-6 * cost + 1e-12;
                    break;
                }
                mu *= 10.0;
                if step_max < 1e-10 {
                    break;
                }
            }
            if !improved || step_max < 1e-8 {
                break;
            }
        }
        p.canonicalize_rotation();
        for a in p.angles_mut() {
            *a = wrap_angle(*a);
        }
        cost
    }

    /// Rigid alignment of the rest pose of `shape` to the targets (weighted Kabsch), as a start.
    pub fn rigid_start(
        &self,
        shape: &HandShape,
        targets: &[Vector3<f64>],
        ws: &mut Workspace,
    ) -> HandParams {
        let mut p = HandParams::default();
        p.set_shape(shape);
        self.model.fkine_into(&p.0, &mut ws.joints);
        let (mut mc, mut tc, mut wsum) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for ((e, t), &w) in self.map.entries.iter().zip(targets).zip(&self.init_weights) {
            mc += combine(&e.model, &ws.joints) * w;
            tc += t * w;
            wsum += w;
        }
        mc /= wsum;
        tc /= wsum;
        let mut h = Matrix3::zeros();
        for ((e, t), &w) in self.map.entries.iter().zip(targets).zip(&self.init_weights) {
            let a = combine(&e.model, &ws.joints) - mc;
            let b = t - tc;
            h += a * b.transpose() * w;
        }
        let r = kabsch(&h);
        // Model points are relative to MMCP at the origin: R·m + b_t should match the targets.
        let bt = tc - r * mc;
        p.0[0..3].copy_from_slice(bt.as_slice());
        let aa = Rotation3::from_matrix_unchecked(r).scaled_axis();
        p.0[3..6].copy_from_slice(aa.as_slice());
        p
    }

    /// Fit the pose of one frame with the shape fixed, from a rigid start and optionally from a
    /// previous pose; keeps the better.
    pub fn fit_pose(
        &self,
        shape: &HandShape,
        targets: &[Vector3<f64>],
        previous: Option<&HandPose>,
        ws: &mut Workspace,
    ) -> Result<HandParams> {
        self.check_targets(targets)?;
        let mut best = self.rigid_start(shape, targets, ws);
        let mut best_cost = self.solve(&self.pose_set, &mut best, targets, shape, 0.0, ws);
        if let Some(prev) = previous {
            let mut p = HandParams::from_parts(shape, prev);
            let c = self.solve(&self.pose_set, &mut p, targets, shape, 0.0, ws);
            if c < best_cost {
                best = p;
                best_cost = c;
            }
        }
        let _ = best_cost;
        Ok(best)
    }

    /// Refine the pose of `p` toward `targets` with its shape held, starting from `p` itself
    /// (no rigid start): at most `max_iterations` Levenberg–Marquardt steps. Returns the final
    /// cost (mm², with the angle prior). For a tracker that holds a user's shape and corrects
    /// each frame's estimate with it.
    pub fn refine_pose(
        &self,
        p: &mut HandParams,
        targets: &[Vector3<f64>],
        ws: &mut Workspace,
    ) -> Result<f64> {
        self.check_targets(targets)?;
        let shape = p.shape();
        Ok(self.solve(&self.pose_set, p, targets, &shape, 0.0, ws))
    }

    /// Fit pose and shape of one frame (shape regularised toward `prior`).
    pub fn fit_frame_with_shape(
        &self,
        prior: &HandShape,
        targets: &[Vector3<f64>],
        ws: &mut Workspace,
    ) -> Result<HandParams> {
        let mut p = self.fit_pose(prior, targets, None, ws)?;
        self.solve(
            &self.all_set,
            &mut p,
            targets,
            prior,
            self.config.shape_prior,
            ws,
        );
        Ok(p)
    }

    fn check_targets(&self, targets: &[Vector3<f64>]) -> Result<()> {
        if targets.len() != self.entries() {
            return Err(HandError::TargetCount {
                expected: self.entries(),
                got: targets.len(),
            });
        }
        for (i, t) in targets.iter().enumerate() {
            if !t.iter().all(|v| v.is_finite()) {
                return Err(HandError::NonFiniteJoint { joint: i });
            }
        }
        Ok(())
    }

    /// The prior shape rescaled to the size of the targets (median over sampled frames of
    /// the best similarity scale of the rest pose).
    pub fn scaled_prior(&self, targets: &[Vector3<f64>]) -> HandShape {
        let m = self.entries();
        let frames = targets.len() / m;
        let mut ws = Workspace::default();
        let prior = self.config.prior_shape;
        let mut p = HandParams::default();
        p.set_shape(&prior);
        self.model.fkine_into(&p.0, &mut ws.joints);
        let mut model_pts = Vec::with_capacity(m);
        self.map.model_points_into(&ws.joints, &mut model_pts);
        let step = (frames / 200).max(1);
        let mut scales: Vec<f64> = (0..frames)
            .step_by(step)
            .filter_map(|f| {
                let t = &targets[f * m..(f + 1) * m];
                spread(t, &self.init_weights)
                    .map(|s| s / spread(&model_pts, &self.init_weights).unwrap_or(s))
            })
            .collect();
        if scales.is_empty() {
            return prior;
        }
        scales.sort_by(|a, b| a.total_cmp(b));
        let k = scales[scales.len() / 2].clamp(0.5, 2.0);
        let mut s = prior;
        for v in s.0.iter_mut() {
            *v *= k;
        }
        s
    }

    /// Fit many frames of one subject. `targets` holds `frames × entries` points.
    pub fn fit_frames(&self, targets: &[Vector3<f64>], mode: &ShapeMode) -> Result<FitOutcome> {
        let m = self.entries();
        if targets.is_empty() {
            return Err(HandError::NoFrames);
        }
        if targets.len() % m != 0 {
            return Err(HandError::TargetCount {
                expected: m,
                got: targets.len() % m,
            });
        }
        for f in targets.chunks(m) {
            self.check_targets(f)?;
        }
        let frames = targets.len() / m;
        let mut params = vec![HandParams::default(); frames];
        let shape = match mode {
            ShapeMode::Fixed(s) => {
                self.pose_pass(targets, s, &mut params, false, true);
                Some(*s)
            }
            ShapeMode::PerFrame => {
                let prior = self.scaled_prior(targets);
                params
                    .par_iter_mut()
                    .zip(targets.par_chunks(m))
                    .for_each_init(Workspace::default, |ws, (p, t)| {
                        *p = self
                            .fit_frame_with_shape(&prior, t, ws)
                            .expect("targets checked above");
                    });
                None
            }
            ShapeMode::Shared => {
                let prior = self.scaled_prior(targets);
                let mut shape = prior;
                self.pose_pass(targets, &shape, &mut params, false, true);
                let mut last = self.total_cost(targets, &params);
                for _ in 0..self.config.rounds {
                    shape = self.shape_step(targets, &mut params, &shape, &prior, 6);
                    self.pose_pass(targets, &shape, &mut params, true, true);
                    let c = self.total_cost(targets, &params);
                    let done = (last - c) <= 1e-5 * last;
                    last = c;
                    if done {
                        break;
                    }
                }
                Some(shape)
            }
        };
        let residuals_mm = self.residuals(targets, &params);
        Ok(FitOutcome {
            params,
            residuals_mm,
            shape,
        })
    }

    /// Continue a fit from its current parameters: warm pose passes (and shape steps for a
    /// shared shape) under this fitter's settings. With the limits free this lets a fit that
    /// was made inside the limits move to its unconstrained optimum nearby, so the angles it
    /// then leaves the limits with are the ones the data asks for.
    pub fn refine(
        &self,
        targets: &[Vector3<f64>],
        outcome: &mut FitOutcome,
        mode: &ShapeMode,
    ) -> Result<()> {
        let m = self.entries();
        if targets.len() != outcome.params.len() * m {
            return Err(HandError::TargetCount {
                expected: outcome.params.len() * m,
                got: targets.len(),
            });
        }
        let params = &mut outcome.params;
        match (mode, outcome.shape) {
            (ShapeMode::Shared, Some(mut shape)) => {
                let prior = self.scaled_prior(targets);
                let mut last = self.total_cost(targets, params);
                for _ in 0..self.config.rounds {
                    self.pose_pass(targets, &shape, params, true, false);
                    shape = self.shape_step(targets, params, &shape, &prior, 4);
                    let c = self.total_cost(targets, params);
                    let done = (last - c) <= 1e-5 * last;
                    last = c;
                    if done {
                        break;
                    }
                }
                self.pose_pass(targets, &shape, params, true, false);
                outcome.shape = Some(shape);
            }
            (ShapeMode::Fixed(shape), _) => self.pose_pass(targets, shape, params, true, false),
            _ => {
                let prior = self.scaled_prior(targets);
                params
                    .par_iter_mut()
                    .zip(targets.par_chunks(m))
                    .for_each_init(Workspace::default, |ws, (p, t)| {
                        self.solve(&self.all_set, p, t, &prior, self.config.shape_prior, ws);
                    });
            }
        }
        outcome.residuals_mm = self.residuals(targets, params);
        Ok(())
    }

    /// Pose fits of all frames with one shape. Frames run in parallel chunks; inside a chunk
    /// each frame also starts from its predecessor's pose (sequences are usually video).
    /// `warm`: also start from the frame's own current pose.
    fn pose_pass(
        &self,
        targets: &[Vector3<f64>],
        shape: &HandShape,
        params: &mut [HandParams],
        warm: bool,
        from_previous: bool,
    ) {
        let m = self.entries();
        const CHUNK: usize = 64;
        params
            .par_chunks_mut(CHUNK)
            .zip(targets.par_chunks(m * CHUNK))
            .for_each_init(Workspace::default, |ws, (ps, ts)| {
                let mut prev: Option<HandPose> = None;
                for (p, t) in ps.iter_mut().zip(ts.chunks(m)) {
                    let mut best = if warm {
                        let mut q = *p;
                        q.set_shape(shape);
                        let c = self.solve(&self.pose_set, &mut q, t, shape, 0.0, ws);
                        Some((q, c))
                    } else {
                        None
                    };
                    let mut consider = |q: HandParams, ws: &mut Workspace| {
                        let c = self.data_cost(&q, t, ws)
                            + self.prior_cost(&self.pose_set, &q, shape, 0.0);
                        if best.as_ref().is_none_or(|b| c < b.1) {
                            best = Some((q, c));
                        }
                    };
                    if !warm {
                        let q = self
                            .fit_pose(shape, t, prev.as_ref(), ws)
                            .expect("targets checked by the caller");
                        consider(q, ws);
                    } else if let (true, Some(pr)) = (from_previous, prev) {
                        let mut q = HandParams::from_parts(shape, &pr);
                        self.solve(&self.pose_set, &mut q, t, shape, 0.0, ws);
                        consider(q, ws);
                    }
                    let (q, _) = best.expect("one start always runs");
                    *p = q;
                    prev = Some(q.pose());
                }
            });
    }

    fn total_cost(&self, targets: &[Vector3<f64>], params: &[HandParams]) -> f64 {
        let m = self.entries();
        params
            .par_iter()
            .zip(targets.par_chunks(m))
            .map_init(Workspace::default, |ws, (p, t)| self.data_cost(p, t, ws))
            .sum()
    }

    /// Gauss–Newton/LM steps on the shared shape with every frame's pose held.
    fn shape_step(
        &self,
        targets: &[Vector3<f64>],
        params: &mut [HandParams],
        shape: &HandShape,
        prior: &HandShape,
        iterations: usize,
    ) -> HandShape {
        let m = self.entries();
        let n = params::N_SHAPE;
        let w_s = self.config.shape_prior;
        let set = &self.shape_set;
        let prior_cost = |s: &HandShape| -> f64 {
            s.0.iter()
                .zip(prior.0.iter())
                .map(|(a, b)| w_s * (a - b) * (a - b))
                .sum()
        };
        let mut shape = *shape;
        let mut cost = self.total_cost(targets, params) + prior_cost(&shape);
        let mut mu = 1e-4;
        for _ in 0..iterations {
            let (jtj, g) = params
                .par_iter()
                .zip(targets.par_chunks(m))
                .fold(
                    || (vec![0.0; n * n], vec![0.0; n], Workspace::default()),
                    |(mut jtj, mut g, mut ws), (p, t)| {
                        let mut q = *p;
                        q.set_shape(&shape);
                        self.model
                            .fkine_with_jacobian(&q, &mut ws.joints, &mut ws.jac);
                        let Workspace {
                            jac, joints, rows, ..
                        } = &mut ws;
                        self.accumulate(set, joints, jac, t, &mut jtj, &mut g, rows);
                        (jtj, g, ws)
                    },
                )
                .map(|(jtj, g, _)| (jtj, g))
                .reduce(
                    || (vec![0.0; n * n], vec![0.0; n]),
                    |(mut a, mut b), (c, d)| {
                        a.iter_mut().zip(c).for_each(|(x, y)| *x += y);
                        b.iter_mut().zip(d).for_each(|(x, y)| *x += y);
                        (a, b)
                    },
                );
            let mut jtj = jtj;
            let mut g = g;
            for k in 0..n {
                jtj[k * n + k] += w_s;
                g[k] += w_s * (shape.0[k] - prior.0[k]);
            }
            let mut accepted = false;
            while mu < 1e10 {
                let mut a = jtj.clone();
                for k in 0..n {
                    a[k * n + k] += mu * (jtj[k * n + k] + 1e-9);
                }
                let mut delta: Vec<f64> = g.iter().map(|v| -v).collect();
                if !cholesky_solve(&mut a, &mut delta, n) {
                    mu *= 10.0;
                    continue;
                }
                let mut trial = shape;
                for (k, d) in delta.iter().enumerate() {
                    trial.0[k] = self.project(params::SHAPE.start + k, shape.0[k] + d);
                }
                if let Some(b) = &self.config.shape_bounds {
                    b.project(&mut trial);
                }
                let shaped: Vec<HandParams> = params
                    .iter()
                    .map(|p| {
                        let mut q = *p;
                        q.set_shape(&trial);
                        q
                    })
                    .collect();
                let c = self.total_cost(targets, &shaped) + prior_cost(&trial);
                if c < cost {
                    cost = c;
                    shape = trial;
                    mu = (mu * 0.3).max(1e-9);
                    accepted = true;
                    break;
                }
                mu *= 10.0;
            }
            if !accepted {
                break;
            }
        }
        for p in params.iter_mut() {
            p.set_shape(&shape);
        }
        shape
    }

    /// Per-entry distances of every frame, mm.
    pub fn residuals(&self, targets: &[Vector3<f64>], params: &[HandParams]) -> Vec<f64> {
        let m = self.entries();
        let mut out = vec![0.0; params.len() * m];
        out.par_chunks_mut(m)
            .zip(params.par_iter().zip(targets.par_chunks(m)))
            .for_each_init(Workspace::default, |ws, (o, (p, t))| {
                self.model.fkine_into(&p.0, &mut ws.joints);
                for ((r, e), tt) in o.iter_mut().zip(&self.map.entries).zip(t) {
                    *r = (combine(&e.model, &ws.joints) - tt).norm();
                }
            });
        out
    }
}

/// The same angle in (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if a > PI || a <= -PI {
        a - TAU * ((a + PI) / TAU).floor()
    } else {
        a
    }
}

fn combine(model: &[(Joint, f64)], joints: &Joints) -> Vector3<f64> {
    let mut p = Vector3::zeros();
    for &(j, w) in model {
        p += joints[j.index()] * w;
    }
    p
}

/// Weights of the rigid start: points fixed to the palm count most.
fn init_weight(j: Joint) -> f64 {
    match j.index() {
        0..=5 => 1.0,
        i => match (i - 6) % 3 {
            0 => 0.5,
            1 => 0.25,
            _ => 0.1,
        },
    }
}

/// Weighted RMS distance of points from their weighted centroid.
fn spread(points: &[Vector3<f64>], w: &[f64]) -> Option<f64> {
    let ws: f64 = w.iter().sum();
    let c = points
        .iter()
        .zip(w)
        .fold(Vector3::zeros(), |a, (p, &w)| a + p * w)
        / ws;
    let v: f64 = points
        .iter()
        .zip(w)
        .map(|(p, &w)| w * (p - c).norm_squared())
        .sum::<f64>()
        / ws;
    (v > 1e-9).then(|| v.sqrt())
}

/// The rotation R minimising Σ‖R a − b‖² for the covariance `h = Σ a bᵀ`.
fn kabsch(h: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = h.svd(true, true);
    let (u, vt) = match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => (u, vt),
        _ => return Matrix3::identity(),
    };
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let mut s = Matrix3::identity();
    s[(2, 2)] = d;
    v * s * u.transpose()
}

/// Solves `A x = b` in place for symmetric positive definite `A` (n×n, row-major); `false`
/// if `A` is not positive definite.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k * n + i] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    true
}

/// Number of frames whose angles leave the limits.
pub fn frames_outside_limits(params: &[HandParams], limits: &JointLimits) -> usize {
    params
        .iter()
        .filter(|p| {
            p.angles()
                .iter()
                .enumerate()
                .any(|(i, &a)| limits.violation(i, a) > 0.0)
        })
        .count()
}
