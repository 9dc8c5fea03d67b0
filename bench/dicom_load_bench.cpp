// DICOM series loading speed (MB/s of decoded int16 samples): a 512x512x300
// CT phantom series written with the phantom writer into a temporary folder,
// and the real series in ../shared/data/real (override: $ISOCAST_REAL_DATA).
// Each runs with 1 and 2 worker threads to show the parallel decode.
#include <benchmark/benchmark.h>
#include <tbb/global_control.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>

#include "io/dicom.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"

namespace {

namespace fs = std::filesystem;

fs::path real_data_root() {
  if (const char* env = std::getenv("ISOCAST_REAL_DATA"); env && *env) return env;
  // Same place as the top-level CMakeLists' default: beside the source tree.
  return fs::path(__FILE__).parent_path().parent_path() / ".." / "shared" / "data" / "real";
}

// The phantom series, written once and removed at exit.
class PhantomSeries {
 public:
  static const fs::path& dir() {
    static PhantomSeries s;
    return s.dir_;
  }
  ~PhantomSeries() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

 private:
  PhantomSeries() {
    dir_ = fs::temp_directory_path() / ("isocast_dicom_bench_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    isocast::PhantomOptions o;
    o.slices = 300;
    isocast::write_dicom_series(isocast::make_phantom("sphere", o), dir_);
  }
  fs::path dir_;
};

void load(benchmark::State& state, const fs::path& dir) {
  if (!fs::exists(dir)) {
    state.SkipWithError(("missing " + dir.string()).c_str());
    return;
  }
  tbb::global_control threads(tbb::global_control::max_allowed_parallelism, static_cast<std::size_t>(state.range(0)));
  isocast::LoadOptions options;
  options.allow_nonuniform = true;
  double bytes = 0;
  for (auto _ : state) {
    const isocast::Volume v = isocast::load_dicom(dir, options);
    bytes += static_cast<double>(v.voxel_count()) * 2;
    benchmark::DoNotOptimize(v.samples);
  }
  state.counters["MB/s"] = benchmark::Counter(bytes / 1e6, benchmark::Counter::kIsRate);
}

void BM_DicomLoadPhantomCt512x512x300(benchmark::State& state) { load(state, PhantomSeries::dir()); }
BENCHMARK(BM_DicomLoadPhantomCt512x512x300)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2);

}  // namespace

int main(int argc, char** argv) {
  const std::pair<const char*, const char*> real[] = {
      {"PhilipsCT_512x512x54_uncompressed", "dcm_qa_ct/In/Philips/S21610/S2010"},
      {"SiemensMR_128x128x96_jpeg_lossless", "dcm_qa_frag/In/5001_anat-T1w_acq-tfl"},
      {"SiemensMR_128x128x96_jpeg2000", "dcm_qa_frag/In/6001_anat-T1w_acq-tfl"},
      {"IbsiCT_198x202x59_implicit", "ibsi-sts001/ibsi_validation/dicom/STS_001/CT/image"},
  };
  for (const auto& [name, rel] : real) {
    const fs::path dir = real_data_root() / rel;
    benchmark::RegisterBenchmark((std::string("BM_DicomLoadReal/") + name).c_str(),
                                 [dir](benchmark::State& s) { load(s, dir); })
        ->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
  }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
