#include "io/dicom_resample.h"

#include <algorithm>
#include <cmath>

namespace isocast::dicom {

std::vector<Blend> uniform_blends(const std::vector<double>& depths) {
  const std::size_t n = depths.size();
  if (n < 2) return {};
  std::vector<double> gaps;
  for (std::size_t k = 0; k + 1 < n; ++k) gaps.push_back(depths[k + 1] - depths[k]);
  std::nth_element(gaps.begin(), gaps.begin() + static_cast<std::ptrdiff_t>(gaps.size() / 2), gaps.end());
  const double median = gaps[gaps.size() / 2];
  const double span = depths.back() - depths.front();
  const double wanted = median > 0 ? std::round(span / median) + 1 : static_cast<double>(n);
  const std::size_t m = static_cast<std::size_t>(std::clamp(wanted, 2.0, 4.0 * static_cast<double>(n)));
  std::vector<Blend> out(m);
  std::size_t k = 0;
  for (std::size_t j = 0; j < m; ++j) {
    const double t = depths.front() + span * static_cast<double>(j) / static_cast<double>(m - 1);
    while (k + 2 < n && depths[k + 1] < t) ++k;
    double w = std::clamp((t - depths[k]) / (depths[k + 1] - depths[k]), 0.0, 1.0);
    if (w < 1e-9) w = 0;
    if (w > 1 - 1e-9) w = 1;
    out[j] = {k, k + 1, w};
  }
  return out;
}

std::vector<float> blend_slices(const std::vector<float>& in, std::size_t slice, const std::vector<Blend>& blends) {
  std::vector<float> out(slice * blends.size());
  for (std::size_t j = 0; j < blends.size(); ++j) {
    const Blend& b = blends[j];
    const float* a = in.data() + b.k0 * slice;
    const float* c = in.data() + b.k1 * slice;
    float* o = out.data() + j * slice;
    if (b.w == 0) std::copy_n(a, slice, o);
    else if (b.w == 1) std::copy_n(c, slice, o);
    else
      for (std::size_t p = 0; p < slice; ++p) o[p] = static_cast<float>((1 - b.w) * a[p] + b.w * c[p]);
  }
  return out;
}

}  // namespace isocast::dicom
