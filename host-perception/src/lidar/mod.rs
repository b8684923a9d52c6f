//! LiDAR detection of retro-reflectors: `sensor_msgs/PointCloud2` decoding by the
//! message's own field list ([`cloud`]), a reflectivity or intensity filter
//! ([`filter`]), and clustering of the kept points, by K-means with a forced count
//! ([`kmeans`], the paper's `m = n + 1`) or by radius ([`euclid`], the default; see
//! `docs/tuning.md` for the comparison).
//!
//! [`LidarDetector`] owns every buffer it needs, so after the first scans it does not
//! allocate.

pub mod cloud;
pub mod euclid;
pub mod filter;
pub mod kmeans;
pub mod surface;

pub use cloud::{CloudError, CloudLayout, OusterPoint, ouster_fields};
pub use euclid::EuclidParams;
pub use filter::{FilterParams, FilterStats, KeptPoint, Threshold, ValueField};
pub use kmeans::KMeansParams;
pub use surface::SurfaceParams;

use crate::ros::PointCloud2;
use subtrack_core::LidarCentroid;

/// One cluster of bright points, in the LiDAR frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Cluster {
    /// Centroid (mean of the points) and point count.
    pub centroid: LidarCentroid,
    /// Smallest x, y, z of the points (for drawing a box).
    pub min: [f32; 3],
    /// Largest x, y, z of the points.
    pub max: [f32; 3],
    /// Mean of the thresholded value over the points.
    pub mean_value: f32,
    /// Points that lie on a surface with the rock around them ([`surface`]).
    pub surface_points: u32,
}

impl Cluster {
    /// Whether most of the cluster lies on a surface (a sign on a wall or roof): then it
    /// is not a person candidate.
    pub fn on_surface(&self) -> bool {
        2 * self.surface_points > self.centroid.points
    }
}

/// Builds the clusters labelled `0..k` in `labels` (one label per point; labels ≥ k
/// are ignored) and appends the non-empty ones to `out` in label order.
pub(crate) fn collect_clusters(
    points: &[KeptPoint],
    labels: &[u32],
    k: usize,
    acc: &mut Vec<[f64; 4]>,
    out: &mut Vec<Cluster>,
) {
    let first = out.len();
    out.resize(
        first + k,
        Cluster {
            min: [f32::INFINITY; 3],
            max: [f32::NEG_INFINITY; 3],
            ..Default::default()
        },
    );
    // Accumulate in f64 per cluster for a centroid independent of point order.
    acc.clear();
    acc.resize(k, [0f64; 4]);
    for (p, &l) in points.iter().zip(labels) {
        let l = l as usize;
        if l >= k {
            continue;
        }
        let c = &mut out[first + l];
        c.centroid.points += 1;
        c.surface_points += u32::from(p.on_surface);
        for (d, &v) in p.p.iter().enumerate() {
            c.min[d] = c.min[d].min(v);
            c.max[d] = c.max[d].max(v);
            acc[l][d] += f64::from(v);
        }
        acc[l][3] += f64::from(p.value);
    }
    for (l, a) in acc.iter().enumerate() {
        let c = &mut out[first + l];
        let n = f64::from(c.centroid.points.max(1));
        c.centroid.x = (a[0] / n) as f32;
        c.centroid.y = (a[1] / n) as f32;
        c.centroid.z = (a[2] / n) as f32;
        c.mean_value = (a[3] / n) as f32;
    }
    let mut write = first;
    for read in first..out.len() {
        if out[read].centroid.points > 0 {
            out.swap(write, read);
            write += 1;
        }
    }
    out.truncate(write);
}

/// Which clustering turns kept points into clusters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClusterMethod {
    /// Radius clustering (the default: one vest is one cluster).
    Euclidean(EuclidParams),
    /// K-means with `m = n + 1` clusters, `n` the event clusters of the matching
    /// window (the paper's rule).
    KMeans(KMeansParams),
}

impl Default for ClusterMethod {
    fn default() -> Self {
        Self::Euclidean(EuclidParams::default())
    }
}

/// Parameters of the LiDAR detector.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LidarParams {
    /// The point filter.
    pub filter: FilterParams,
    /// The clustering.
    pub method: ClusterMethod,
    /// Which kept points lie on a surface (organized clouds only).
    pub surface: SurfaceParams,
}

/// One scan's detections.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScanDetections {
    /// Filter counts.
    pub stats: FilterStats,
    /// The threshold used (differs from the fixed one when adaptive).
    pub threshold: f32,
    /// The clusters, largest first (ties in the clustering's order).
    pub clusters: Vec<Cluster>,
    /// K-means iterations run (0 for radius clustering).
    pub iterations: u32,
}

/// Decode, filter and cluster, with storage made once and reused every scan.
#[derive(Debug, Clone, Default)]
pub struct LidarDetector {
    params: LidarParams,
    kept: Vec<KeptPoint>,
    kmeans: kmeans::KMeans,
    euclid: euclid::Euclid,
    out: ScanDetections,
}

impl LidarDetector {
    /// A detector with the given parameters.
    pub fn new(params: LidarParams) -> Self {
        Self {
            params,
            ..Default::default()
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &LidarParams {
        &self.params
    }

    /// The points the last scan kept (for display).
    pub fn kept(&self) -> &[KeptPoint] {
        &self.kept
    }

    /// Detects the reflector clusters of one scan; `event_clusters` is `n`, the event
    /// clusters of the matching window (used by K-means as `m = n + 1`).
    pub fn detect(
        &mut self,
        cloud: &PointCloud2<'_>,
        event_clusters: usize,
    ) -> Result<&ScanDetections, CloudError> {
        let layout = CloudLayout::of(cloud, self.params.filter.field.name())?;
        let (stats, threshold) =
            filter::filter(&layout, &cloud.data, &self.params.filter, &mut self.kept);
        let (surface, min_range) = (&self.params.surface, self.params.filter.min_range);
        surface::mark(
            &layout,
            &cloud.data,
            surface,
            (threshold, min_range),
            &mut self.kept,
        );
        self.out.stats = stats;
        self.out.threshold = threshold;
        let kept = std::mem::take(&mut self.kept);
        self.cluster(&kept, event_clusters);
        self.kept = kept;
        Ok(&self.out)
    }

    /// Clusters points filtered elsewhere (the Ouster UDP input keeps them at decode
    /// time) and records the filter's counts and threshold, as [`LidarDetector::detect`]
    /// does for a `PointCloud2`.
    pub fn detect_kept(
        &mut self,
        kept: &[KeptPoint],
        stats: FilterStats,
        threshold: f32,
        event_clusters: usize,
    ) -> &ScanDetections {
        self.out.stats = stats;
        self.out.threshold = threshold;
        self.cluster(kept, event_clusters);
        &self.out
    }

    /// Clusters already-filtered points (`event_clusters` is `n`, as in
    /// [`LidarDetector::detect`]); the clusters are also kept in the last detections.
    pub fn cluster(&mut self, kept: &[KeptPoint], event_clusters: usize) -> &[Cluster] {
        self.out.clusters.clear();
        self.out.iterations = 0;
        match self.params.method {
            ClusterMethod::Euclidean(p) => self.euclid.run(kept, &p, &mut self.out.clusters),
            ClusterMethod::KMeans(p) => {
                self.out.iterations =
                    self.kmeans
                        .run(kept, event_clusters + 1, &p, &mut self.out.clusters)
            }
        }
        // Largest first; the sort is stable, so ties keep the clustering's order.
        self.out
            .clusters
            .sort_by_key(|c| std::cmp::Reverse(c.centroid.points));
        &self.out.clusters
    }
}
