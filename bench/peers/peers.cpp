// The extract-then-render peer of issue 13, what a user would pick instead
// of isocast: VTK 9 vtkFlyingEdges3D (Schroeder, Maynard and Geveci 2015,
// "Flying edges: a high-performance scalable isocontouring algorithm") on
// the samples -> a triangle mesh in world space -> an Embree 3 BVH -> the
// same camera rays as isocast's (render/camera.h), first hit per pixel,
// on `--threads` threads. Beside it, in-process through the pipeline façade
// (render/pipeline.h, what `isocast render` runs), isocast's default and
// exact frames: the depth errors of the mesh and of isocast's default mode
// against the exact mode, in voxels of the smallest spacing.
//
//   peers [--input FILE|DIR] --iso V [--view oblique|below|perspective]
//         [--size 512] [--threads 2] [--repeat 5] [--scene-out FILE]
//
// Prints one JSON line. --scene-out writes the scene (render/scene_json.h)
// for `isocast render --scene`, which bench/peers.sh times beside this.
// Built only with -DISOCAST_PEERS=ON and both packages present
// (scripts/setup.sh --peers); never in CI.
#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <iostream>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/load.h"
#include "render/camera.h"
#include "render/grid.h"
#include "render/pipeline.h"
#include "render/scene_json.h"
#include "samples/phantoms.h"
#include "bench/peers/peers_vtk.h"

namespace isocast {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}
constexpr float kNoHit = std::numeric_limits<float>::infinity();

struct Options {
  std::string input, view = "oblique", scene_out;
  double iso = std::nan("");
  int size = 512, threads = 2, repeat = 5;
};

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument(a + ": needs a value");
      return argv[++i];
    };
    if (a == "--input") o.input = value();
    else if (a == "--iso") o.iso = std::stod(value());
    else if (a == "--view") o.view = value();
    else if (a == "--size") o.size = std::stoi(value());
    else if (a == "--threads") o.threads = std::stoi(value());
    else if (a == "--repeat") o.repeat = std::stoi(value());
    else if (a == "--scene-out") o.scene_out = value();
    else throw std::invalid_argument("unknown option " + a);
  }
  if (!std::isfinite(o.iso)) throw std::invalid_argument("--iso: required, finite");
  if (o.size < 1 || o.threads < 1 || o.repeat < 1) throw std::invalid_argument("--size, --threads, --repeat: positive");
  return o;
}

// The views of the benchmark: oblique (30 degrees azimuth, 20 elevation
// from anterior, as `isocast bench`: rays along grid lines would make
// every method exact), from below (looking up +S), and the oblique view in
// perspective. The box's bounding sphere fits the image.
Scene scene_for(const Grid& grid, float iso, int size, const std::string& view) {
  Scene s = default_scene(grid, iso);
  s.width = s.height = size;
  const double dist = length(s.camera.look_at - s.camera.position);
  const Vec3 diag = grid.to_world.transform_vector({grid.nx - 1.0, grid.ny - 1.0, grid.nz - 1.0});
  s.camera.height_mm = 1.02 * length(diag);
  if (view == "below") {
    s.camera.position = s.camera.look_at - Vec3{0, 0, 1} * dist;
    s.camera.up = {0, -1, 0};  // anterior at the top
    return s;
  }
  const double az = 30 * M_PI / 180, el = 20 * M_PI / 180;
  const Vec3 dir{std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), -std::sin(el)};
  s.camera.position = s.camera.look_at - dir * dist;
  if (view == "perspective") {
    const double half = 0.5 * s.camera.height_mm;
    s.camera.projection = Projection::Perspective;
    s.camera.fov_deg = 2 * std::atan(half / std::max(1e-3, dist * 0.6)) * 180 / M_PI;
  } else if (view != "oblique") {
    throw std::invalid_argument("--view: oblique, below or perspective");
  }
  return s;
}

double best_of(int n, const std::function<void()>& f) {
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i < n; ++i) {
    const auto t0 = Clock::now();
    f();
    best = std::min(best, ms_since(t0));
  }
  return best;
}

struct Mesh {
  std::vector<float> xyz;           // world mm
  std::vector<unsigned> triangles;  // 3 per triangle
};

// Flying edges (peers_vtk.cpp), then the points to world mm through the
// grid's affine (vtkImageData of VTK 9.1 would ignore a direction matrix
// in the filter).
Mesh flying_edges(const Grid& grid, float iso) {
  std::vector<double> index_xyz;
  Mesh m;
  grid.visit([&](const auto* v) { vtk_flying_edges(v, grid.nx, grid.ny, grid.nz, iso, &index_xyz, &m.triangles); });
  m.xyz.resize(index_xyz.size());
  for (std::size_t i = 0; i < index_xyz.size(); i += 3) {
    const Vec3 w = grid.to_world.transform_point({index_xyz[i], index_xyz[i + 1], index_xyz[i + 2]});
    m.xyz[i] = static_cast<float>(w.x);
    m.xyz[i + 1] = static_cast<float>(w.y);
    m.xyz[i + 2] = static_cast<float>(w.z);
  }
  return m;
}

struct Bvh {
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  ~Bvh() {
    if (scene) rtcReleaseScene(scene);
    if (device) rtcReleaseDevice(device);
  }
};

void build_bvh(const Mesh& m, int threads, Bvh* b) {
  const std::string config = "threads=" + std::to_string(threads);
  b->device = rtcNewDevice(config.c_str());
  if (!b->device) throw std::runtime_error("Embree: no device");
  b->scene = rtcNewScene(b->device);
  RTCGeometry g = rtcNewGeometry(b->device, RTC_GEOMETRY_TYPE_TRIANGLE);
  const std::size_t nv = m.xyz.size() / 3, nt = m.triangles.size() / 3;
  auto* v = static_cast<float*>(
      rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), nv));
  std::copy(m.xyz.begin(), m.xyz.end(), v);
  auto* t = static_cast<unsigned*>(
      rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), nt));
  std::copy(m.triangles.begin(), m.triangles.end(), t);
  rtcCommitGeometry(g);
  rtcAttachGeometry(b->scene, g);
  rtcReleaseGeometry(g);
  rtcCommitScene(b->scene);
}

// First hit per pixel, mm along the normalised ray (+inf: none), rows in
// parallel on the arena's threads; rtcIntersect1 per ray.
std::vector<float> cast(const Bvh& b, const Camera& cam, int w, int h, tbb::task_arena& arena) {
  std::vector<float> depth(static_cast<std::size_t>(w) * h, kNoHit);
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, h), [&](const tbb::blocked_range<int>& rows) {
      RTCIntersectContext ctx;
      rtcInitIntersectContext(&ctx);
      for (int py = rows.begin(); py < rows.end(); ++py)
        for (int px = 0; px < w; ++px) {
          const Ray ray = cam.ray(px, py);
          RTCRayHit rh{};
          rh.ray.org_x = static_cast<float>(ray.origin.x);
          rh.ray.org_y = static_cast<float>(ray.origin.y);
          rh.ray.org_z = static_cast<float>(ray.origin.z);
          rh.ray.dir_x = static_cast<float>(ray.dir.x);
          rh.ray.dir_y = static_cast<float>(ray.dir.y);
          rh.ray.dir_z = static_cast<float>(ray.dir.z);
          rh.ray.tnear = 0;
          rh.ray.tfar = std::numeric_limits<float>::infinity();
          rh.ray.mask = 0xffffffffu;
          rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
          rtcIntersect1(b.scene, &ctx, &rh);
          if (rh.hit.geomID != RTC_INVALID_GEOMETRY_ID) depth[static_cast<std::size_t>(py) * w + px] = rh.ray.tfar;
        }
    });
  });
  return depth;
}

// Layer 0 of the first tissue.
std::vector<float> first_depth(const LayerFrame& f) {
  return {f.tissues.at(0).depth.begin(), f.tissues[0].depth.begin() + static_cast<std::ptrdiff_t>(f.pixels())};
}

// Errors against the exact depths, in voxels: over pixels both hit; and
// the pixels where one hits and the other does not.
nlohmann::json errors(const std::vector<float>& d, const std::vector<float>& exact, double voxel) {
  std::vector<double> e;
  std::int64_t disagree = 0, hits = 0;
  for (std::size_t p = 0; p < d.size(); ++p) {
    const bool a = d[p] != kNoHit, b = exact[p] != kNoHit;
    hits += b;
    if (a != b) ++disagree;
    if (a && b) e.push_back(std::abs(static_cast<double>(d[p]) - exact[p]) / voxel);
  }
  nlohmann::json j{{"exact_hits", hits}, {"hit_miss_disagreements", disagree}};
  if (e.empty()) return j;
  double sum = 0;
  for (double x : e) sum += x;
  std::sort(e.begin(), e.end());
  j["mean"] = sum / static_cast<double>(e.size());
  j["p99"] = e[std::min(e.size() - 1, static_cast<std::size_t>(0.99 * static_cast<double>(e.size())))];
  j["max"] = e.back();
  return j;
}

int run(int argc, char** argv) {
  const Options o = parse(argc, argv);
  const auto grid = std::make_shared<const Grid>(Grid::from_volume(o.input.empty() ? make_phantom("head") : load_volume(o.input)));
  const Scene scene = scene_for(*grid, static_cast<float>(o.iso), o.size, o.view);
  if (!o.scene_out.empty()) std::ofstream(o.scene_out) << scene_to_json(scene) << "\n";
  double voxel = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) voxel = std::min(voxel, length(grid->to_world.column(a)));

  vtk_threads(o.threads);
  tbb::task_arena arena(o.threads);
  // The peer: extraction, BVH build, cast; each the best of --repeat
  // (extraction and build at most 3: each is a whole pass).
  Mesh mesh;
  const int whole = std::min(o.repeat, 3);
  const double extract_ms = best_of(whole, [&] { mesh = flying_edges(*grid, static_cast<float>(o.iso)); });
  double bvh_ms = std::numeric_limits<double>::infinity();
  std::unique_ptr<Bvh> bvh;
  for (int i = 0; i < whole; ++i) {
    auto b = std::make_unique<Bvh>();
    const auto t0 = Clock::now();
    build_bvh(mesh, o.threads, b.get());
    bvh_ms = std::min(bvh_ms, ms_since(t0));
    bvh = std::move(b);
  }
  const Camera cam(scene.camera, scene.width, scene.height);
  std::vector<float> peer_depth;
  const double cast_ms = best_of(o.repeat, [&] { peer_depth = cast(*bvh, cam, scene.width, scene.height, arena); });

  // isocast through the façade, in-process: default and exact mode.
  Pipeline pipeline(grid);
  Scene exact_scene = scene;
  exact_scene.traversal.exact = true;
  LayerFrame frame, exact;
  arena.execute([&] {
    frame = pipeline.layers(scene)->render(o.threads);
    exact = pipeline.layers(exact_scene)->render(o.threads);
  });
  const std::vector<float> exact_depth = first_depth(exact);

  const nlohmann::json j{{"dims", {grid->nx, grid->ny, grid->nz}},
                         {"voxel_mm", voxel},
                         {"view", o.view},
                         {"size", o.size},
                         {"threads", o.threads},
                         {"iso", o.iso},
                         {"triangles", mesh.triangles.size() / 3},
                         {"vertices", mesh.xyz.size() / 3},
                         {"flying_edges_ms", extract_ms},
                         {"bvh_ms", bvh_ms},
                         {"embree_cast_ms", cast_ms},
                         {"peer_iso_change_ms", extract_ms + bvh_ms + cast_ms},
                         {"embree_error", errors(peer_depth, exact_depth, voxel)},
                         {"isocast_error", errors(first_depth(frame), exact_depth, voxel)},
                         {"isocast_exact_render_ms", exact.stats.render_ms}};
  std::cout << j.dump() << std::endl;
  return 0;
}

}  // namespace
}  // namespace isocast

int main(int argc, char** argv) {
  try {
    return isocast::run(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "peers: %s\n", e.what());
    return 1;
  }
}
