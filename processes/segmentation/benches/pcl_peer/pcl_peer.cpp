// PCL baseline peer of the rescue-grasp segmentation (benchmark only, not CI).
//
// Reads the organized OSD clouds <dataset>/pcd/<scene>.pcd (the clouds the depth PNGs were
// derived from), segments each with one of PCL's methods, writes <out>/<scene>_segments.png
// (uint16, 640x480, 0 = no segment, in the same format as `segmentation eval --out`, so that
// `eval`'s metrics score it) and reports the per-frame time (file loading excluded):
//
//   rg         NormalEstimation (k = 50, KdTree) + RegionGrowing (Rabbani et al.; the
//              parameters of the PCL region growing tutorial: 30 neighbours, smoothness
//              3 degrees, curvature 1.0, clusters of at least 50 points)
//   organized  IntegralImageNormalEstimation + OrganizedMultiPlaneSegmentation (planes of
//              at least 10000 points) + OrganizedConnectedComponentSegmentation with an
//              EuclideanClusterComparator (1 cm) on the rest (PCL's organized segmentation
//              demo); clusters of at least 50 points
//
//   pcl_peer --dataset DIR --out OUTDIR [--method rg|organized] [--subsample N]
//
// --subsample N keeps every N-th row and column (as the Rust segmentation's 2x
// subsampling), segments that cloud and upsamples the labels by nearest neighbour.
// Output: one line per scene, then as the last line one JSON object with the median
// per-frame time: {"pcl_region_growing_ms": ...} or {"pcl_organized_ms": ...}.
// Runs on one thread (no OpenMP classes).

#include <pcl/features/integral_image_normal.h>
#include <pcl/features/normal_3d.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/png_io.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/segmentation/euclidean_cluster_comparator.h>
#include <pcl/segmentation/organized_connected_component_segmentation.h>
#include <pcl/segmentation/organized_multi_plane_segmentation.h>
#include <pcl/segmentation/region_growing.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <limits>
#include <string>
#include <vector>

using PointT = pcl::PointXYZ;
using Cloud = pcl::PointCloud<PointT>;
namespace fs = std::filesystem;

static double now_ms() {
  using namespace std::chrono;
  return duration<double, std::milli>(steady_clock::now().time_since_epoch()).count();
}

// Region growing; labels (size = cloud size) get 1..K, 0 = none.
static void region_growing(const Cloud::Ptr& cloud, std::vector<unsigned short>& labels) {
  pcl::IndicesPtr valid(new pcl::Indices);
  for (std::size_t i = 0; i < cloud->size(); ++i) {
    const auto& p = (*cloud)[i];
    if (std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z)) valid->push_back(i);
  }
  pcl::search::Search<PointT>::Ptr tree(new pcl::search::KdTree<PointT>);
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  pcl::NormalEstimation<PointT, pcl::Normal> ne;
  ne.setSearchMethod(tree);
  ne.setInputCloud(cloud);
  ne.setIndices(valid);
  ne.setKSearch(50);
  ne.compute(*normals);
  // NormalEstimation with indices outputs one normal per index; region growing wants them
  // per point of the input cloud.
  pcl::PointCloud<pcl::Normal>::Ptr full(new pcl::PointCloud<pcl::Normal>);
  full->resize(cloud->size());
  for (std::size_t k = 0; k < valid->size(); ++k) (*full)[(*valid)[k]] = (*normals)[k];
  pcl::RegionGrowing<PointT, pcl::Normal> reg;
  reg.setMinClusterSize(50);
  reg.setMaxClusterSize(10000000);
  reg.setSearchMethod(tree);
  reg.setNumberOfNeighbours(30);
  reg.setInputCloud(cloud);
  reg.setIndices(valid);
  reg.setInputNormals(full);
  reg.setSmoothnessThreshold(3.0 / 180.0 * M_PI);
  reg.setCurvatureThreshold(1.0);
  std::vector<pcl::PointIndices> clusters;
  reg.extract(clusters);
  std::fill(labels.begin(), labels.end(), 0);
  unsigned short id = 0;
  for (const auto& c : clusters) {
    if (id == 65535) break;
    ++id;
    for (auto i : c.indices) labels[i] = id;
  }
}

// Planes + Euclidean clusters of the rest, on the organized cloud.
static void organized(const Cloud::Ptr& cloud, std::vector<unsigned short>& labels) {
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  pcl::IntegralImageNormalEstimation<PointT, pcl::Normal> ne;
  ne.setNormalEstimationMethod(ne.COVARIANCE_MATRIX);
  ne.setMaxDepthChangeFactor(0.02f);
  ne.setNormalSmoothingSize(20.0f);
  ne.setInputCloud(cloud);
  ne.compute(*normals);

  pcl::OrganizedMultiPlaneSegmentation<PointT, pcl::Normal, pcl::Label> mps;
  mps.setMinInliers(10000 / static_cast<unsigned>(std::max<std::size_t>(1, 307200 / cloud->size())));
  mps.setAngularThreshold(0.017453 * 2.0);
  mps.setDistanceThreshold(0.02);
  mps.setInputNormals(normals);
  mps.setInputCloud(cloud);
  std::vector<pcl::PlanarRegion<PointT>, Eigen::aligned_allocator<pcl::PlanarRegion<PointT>>> regions;
  std::vector<pcl::ModelCoefficients> coefficients;
  std::vector<pcl::PointIndices> inliers;
  pcl::PointCloud<pcl::Label>::Ptr plane_labels(new pcl::PointCloud<pcl::Label>);
  std::vector<pcl::PointIndices> label_indices;
  std::vector<pcl::PointIndices> boundary_indices;
  mps.segmentAndRefine(regions, coefficients, inliers, plane_labels, label_indices, boundary_indices);

  std::fill(labels.begin(), labels.end(), 0);
  unsigned short id = 0;
  for (const auto& in : inliers) {
    ++id;
    for (auto i : in.indices) labels[i] = id;
  }
  // The rest: the cloud without the plane inliers (masked as NaN, which the connected
  // components skip). This replaces the comparator's label exclusion, whose meaning is
  // inverted in PCL 1.13 (it clusters only the labels in the "exclude" set).
  Cloud::Ptr rest(new Cloud(*cloud));
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t i = 0; i < rest->size(); ++i)
    if (labels[i] != 0) (*rest)[i].x = (*rest)[i].y = (*rest)[i].z = nan;
  auto comparator = std::make_shared<pcl::EuclideanClusterComparator<PointT, pcl::Label>>();
  comparator->setInputCloud(rest);
  comparator->setDistanceThreshold(0.01f, false);
  pcl::PointCloud<pcl::Label> cluster_labels;
  std::vector<pcl::PointIndices> cluster_indices;
  pcl::OrganizedConnectedComponentSegmentation<PointT, pcl::Label> occ(comparator);
  occ.setInputCloud(rest);
  occ.segment(cluster_labels, cluster_indices);
  for (const auto& c : cluster_indices) {
    if (c.indices.size() < 50 || id == 65535) continue;
    ++id;
    for (auto i : c.indices)
      if (labels[i] == 0) labels[i] = id;
  }
}

static int usage() {
  std::cerr << "usage: pcl_peer --dataset DIR --out OUTDIR [--method rg|organized] [--subsample N]\n";
  return 2;
}

int main(int argc, char** argv) {
  std::string dataset, out, method = "rg";
  int subsample = 1;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string { return i + 1 < argc ? argv[++i] : ""; };
    if (a == "--dataset") dataset = next();
    else if (a == "--out") out = next();
    else if (a == "--method") method = next();
    else if (a == "--subsample") subsample = std::atoi(next().c_str());
    else return usage();
  }
  if (dataset.empty() || out.empty() || subsample < 1 || (method != "rg" && method != "organized"))
    return usage();
  const fs::path pcd_dir = fs::path(dataset) / "pcd";
  if (!fs::is_directory(pcd_dir)) {
    std::cerr << pcd_dir << ": not a folder (expected the OSD layout with pcd/)\n";
    return 1;
  }
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(pcd_dir))
    if (e.path().extension() == ".pcd") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  if (files.empty()) {
    std::cerr << pcd_dir << ": no .pcd files\n";
    return 1;
  }
  fs::create_directories(out);
  std::vector<double> times;
  for (const auto& f : files) {
    Cloud::Ptr full(new Cloud);
    if (pcl::io::loadPCDFile<PointT>(f.string(), *full) != 0 || full->height <= 1) {
      std::cerr << f << ": cannot load an organized cloud\n";
      return 1;
    }
    const int W = full->width, H = full->height;
    const int w = W / subsample, h = H / subsample;
    Cloud::Ptr cloud(new Cloud(w, h));
    cloud->is_dense = false;
    for (int v = 0; v < h; ++v)
      for (int u = 0; u < w; ++u) (*cloud)(u, v) = (*full)(u * subsample, v * subsample);
    std::vector<unsigned short> labels(cloud->size(), 0);
    const double t0 = now_ms();
    if (method == "rg") region_growing(cloud, labels);
    else organized(cloud, labels);
    const double ms = now_ms() - t0;
    times.push_back(ms);
    std::vector<unsigned short> image(static_cast<std::size_t>(W) * H, 0);
    unsigned short segments = 0;
    for (int v = 0; v < H; ++v)
      for (int u = 0; u < W; ++u) {
        const int lu = std::min(u / subsample, w - 1), lv = std::min(v / subsample, h - 1);
        const auto& p = (*full)(u, v);
        const bool valid = std::isfinite(p.z);
        const unsigned short l = valid ? labels[static_cast<std::size_t>(lv) * w + lu] : 0;
        image[static_cast<std::size_t>(v) * W + u] = l;
        segments = std::max(segments, l);
      }
    const std::string scene = f.stem().string();
    pcl::io::saveShortPNGFile((fs::path(out) / (scene + "_segments.png")).string(), image.data(), W, H, 1);
    std::printf("scene %s method %s subsample %d ms %.2f segments %u\n", scene.c_str(), method.c_str(),
                subsample, ms, segments);
  }
  std::vector<double> sorted = times;
  std::sort(sorted.begin(), sorted.end());
  const std::size_t n = sorted.size();
  const double median = n % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
  std::printf("{\"%s\":%.3f,\"frames\":%zu,\"subsample\":%d}\n",
              method == "rg" ? "pcl_region_growing_ms" : "pcl_organized_ms", median, n, subsample);
  return 0;
}
