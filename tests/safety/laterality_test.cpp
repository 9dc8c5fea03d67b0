// Laterality end to end: the phantom of laterality.h (markers on the
// patient's left, anterior and superior sides) written in every
// orientation convention the loaders read, then loaded, rendered and
// encoded by the CLI (`isocast render`, `isocast project`) and by the
// service (PNG over HTTP). The markers are found in the decoded images:
//   anterior view (camera at -y looking +y, up +z): left marker on the
//   image's right, superior marker at the top, anterior marker in the
//   middle and nearest (its depth);
//   MPR (render/projection.h, the radiological views): axial seen from the
//   feet (left on the right, anterior at the top), coronal seen from the
//   front (left on the right, superior at the top), sagittal seen from the
//   patient's left (anterior on the left, superior at the top).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "io/image_io.h"
#include "tests/common/testing.h"
#include "tests/safety/laterality.h"
#include "tests/safety/service.h"

namespace isocast::safety {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

constexpr int kSize = 64;
constexpr double kViewMm = 100;  // orthographic view height
const Vec3 kEye{0, -200, 0}, kLookAt{0, 0, 0}, kUp{0, 0, 1};
constexpr double kMprPixelMm = 1.5625;  // 100 mm over 64 pixels

const json kScene = {{"width", kSize},
                     {"height", kSize},
                     {"camera",
                      {{"projection", "orthographic"},
                       {"position", {kEye.x, kEye.y, kEye.z}},
                       {"look_at", {kLookAt.x, kLookAt.y, kLookAt.z}},
                       {"up", {kUp.x, kUp.y, kUp.z}},
                       {"height_mm", kViewMm}}},
                     {"tissues", {{{"iso", kIso}}}}};

PixelPos view_pixel(const Vec3& p) { return project_orthographic(p, kEye, kLookAt, kUp, kViewMm, kSize, kSize); }

// The anterior view's markers: where each one must appear.
std::vector<std::pair<std::string, PixelPos>> anterior_view_markers() {
  return {{"left", view_pixel(kLeft)}, {"superior", view_pixel(kSuperior)}, {"anterior", view_pixel(kAnterior)}};
}

// Depth along the +y ray of pixel (px, py) to the anterior marker's front
// surface: the ray runs at (x, z) offset from the ball's centre.
double anterior_marker_depth(int px, int py) {
  const double u = (px + 0.5) / kSize - 0.5, v = 0.5 - (py + 0.5) / kSize;
  const double x = u * kViewMm, z = v * kViewMm;  // square view: width_mm = height_mm
  const double r2 = kMarkerRadius * kMarkerRadius - (x - kAnterior.x) * (x - kAnterior.x) -
                    (z - kAnterior.z) * (z - kAnterior.z);
  return (kAnterior.y - kEye.y) - std::sqrt(r2);
}

// The reconstructed surface may sit off the ball by less than half a
// sample spacing (2.5 mm); the markers' mirror images are 60 mm away.
constexpr double kDepthToleranceMm = 1.25;

struct MprCase {
  const char* orientation;
  Vec3 right, up;  // image axes of the orientation (render/projection.h)
  std::vector<std::pair<std::string, Vec3>> markers;  // the markers its plane through 0 cuts
};

const std::vector<MprCase>& mpr_cases() {
  static const std::vector<MprCase> cases = {
      {"axial", {1, 0, 0}, {0, -1, 0}, {{"left", kLeft}, {"anterior", kAnterior}}},
      {"coronal", {1, 0, 0}, {0, 0, 1}, {{"left", kLeft}, {"superior", kSuperior}}},
      {"sagittal", {0, 1, 0}, {0, 0, 1}, {{"anterior", kAnterior}, {"superior", kSuperior}}}};
  return cases;
}

json mpr_spec(const MprCase& c) {
  return {{"mode", "mpr"},
          {"width", kSize},
          {"height", kSize},
          {"window", {{"lo", 0}, {"hi", 1000}}},
          {"plane", {{"orientation", c.orientation}, {"point", {0, 0, 0}}, {"pixel_mm", kMprPixelMm}}}};
}

// Pixel (px, py) of an MPR lies at point + ((px + 0.5) - w/2) pixel_mm right
// - ((py + 0.5) - h/2) pixel_mm up, solved for (px, py).
std::vector<std::pair<std::string, PixelPos>> mpr_markers(const MprCase& c) {
  std::vector<std::pair<std::string, PixelPos>> out;
  for (const auto& [name, p] : c.markers)
    out.push_back({name, {dot(p, c.right) / kMprPixelMm + kSize / 2.0 - 0.5,
                          -dot(p, c.up) / kMprPixelMm + kSize / 2.0 - 0.5}});
  return out;
}

// The files of the phantom, plus the oblique DICOM series converted by
// `isocast convert` to NIfTI and NRRD.
std::vector<PhantomFile> all_files(const fs::path& dir) {
  std::vector<PhantomFile> files = write_laterality_files(dir);
  for (const char* out : {"converted.nii.gz", "converted.nrrd"}) {
    std::string log;
    EXPECT_EQ(testing::run(testing::isocast_exe().string() + " convert " + (dir / "dicom_oblique").string() +
                               " --out " + (dir / out).string(),
                           &log),
              0)
        << log;
    files.push_back({std::string("convert-dicom-oblique-to-") + out, out});
  }
  return files;
}

TEST(Laterality, CliRenderAndProjectFollowThePatient) {
  const fs::path dir = testing::scratch_dir("files");
  const fs::path scene = dir / "scene.json";
  std::ofstream(scene) << kScene.dump();
  for (const PhantomFile& f : all_files(dir)) {
    SCOPED_TRACE(f.name);
    const fs::path png = dir / (f.name + ".png"), exr = dir / (f.name + ".exr");
    std::string log;
    ASSERT_EQ(testing::run(testing::isocast_exe().string() + " render --input " + (dir / f.path).string() +
                               " --scene " + scene.string() + " --out " + png.string() + " --depth " + exr.string(),
                           &log),
              0)
        << log;
    expect_blobs_at(read_png(png), anterior_view_markers(), f.name + " anterior view");
    int w = 0, h = 0;
    const std::vector<float> depth = read_depth_exr(exr, &w, &h);
    ASSERT_EQ(w * h, kSize * kSize);
    const PixelPos a = view_pixel(kAnterior);
    const int ax = static_cast<int>(std::lround(a.x)), ay = static_cast<int>(std::lround(a.y));
    EXPECT_NEAR(depth[ay * kSize + ax], anterior_marker_depth(ax, ay), kDepthToleranceMm)
        << "the anterior marker must be the nearest";
    // The default scene of `isocast render` (no --scene) is an anterior view.
    if (f.name == "dicom-flipped") {
      const fs::path plain = dir / (f.name + "-default.png");
      ASSERT_EQ(testing::run(testing::isocast_exe().string() + " render --iso 500 --input " +
                                 (dir / f.path).string() + " --out " + plain.string(),
                             &log),
                0)
          << log;
      expect_anterior_layout(read_png(plain), f.name + " default view");
    }
    // The MPR views of every file go through the service below; here the
    // command runs them for two conventions (each run starts a process).
    if (f.name != "nifti-qform-only" && f.name != "dicom-oblique") continue;
    for (const MprCase& c : mpr_cases()) {
      const fs::path spec = dir / (f.name + "-" + c.orientation + ".json"),
                     out = dir / (f.name + "-" + c.orientation + ".png");
      std::ofstream(spec) << mpr_spec(c).dump();
      ASSERT_EQ(testing::run(testing::isocast_exe().string() + " project --input " + (dir / f.path).string() +
                                 " --spec " + spec.string() + " --out " + out.string(),
                             &log),
                0)
          << log;
      expect_blobs_at(read_png(out), mpr_markers(c), f.name + " " + c.orientation + " MPR");
    }
  }
}

TEST(Laterality, ServiceRenderAndProjectFollowThePatient) {
  const fs::path dir = testing::scratch_dir("data");
  const std::vector<PhantomFile> files = write_laterality_files(dir);
  TestService service(dir);
  for (const PhantomFile& f : files) {
    SCOPED_TRACE(f.name);
    const std::string id = service.load(f.path.string());
    ASSERT_FALSE(id.empty());
    json scene = kScene;
    scene["volume"] = id;
    const auto r = service.post("/v1/renders", scene);
    ASSERT_TRUE(r && r->status == 200) << (r ? r->body : "no answer");
    expect_blobs_at(service.png(r->body), anterior_view_markers(), f.name + " anterior view over HTTP");
    // The volume's default scene (no camera given) is an anterior view too.
    const auto d = service.post("/v1/renders", {{"volume", id}, {"width", kSize}, {"height", kSize},
                                                {"tissues", {{{"iso", kIso}}}}});
    ASSERT_TRUE(d && d->status == 200) << (d ? d->body : "no answer");
    expect_anterior_layout(service.png(d->body), f.name + " default view over HTTP");
    const PixelPos a = view_pixel(kAnterior);
    const int ax = static_cast<int>(std::lround(a.x)), ay = static_cast<int>(std::lround(a.y));
    const json p = service.get_json("/v1/renders/" + r->get_header_value("X-Render-Id") +
                                    "/depth?x=" + std::to_string(ax) + "&y=" + std::to_string(ay));
    ASSERT_TRUE(p["depth_mm"].is_number()) << p.dump();
    EXPECT_NEAR(p["depth_mm"].get<double>(), anterior_marker_depth(ax, ay), kDepthToleranceMm);
    // The hit point lies on the anterior marker's front (LPS: y < 0).
    EXPECT_NEAR(p["point"][1].get<double>(), kEye.y + anterior_marker_depth(ax, ay), kDepthToleranceMm) << p.dump();
    for (const MprCase& c : mpr_cases()) {
      json spec = mpr_spec(c);
      spec["volume"] = id;
      const auto m = service.post("/v1/projections", spec);
      ASSERT_TRUE(m && m->status == 200) << (m ? m->body : "no answer");
      expect_blobs_at(service.png(m->body), mpr_markers(c), f.name + " " + c.orientation + " MPR over HTTP");
    }
  }
}

}  // namespace
}  // namespace isocast::safety
