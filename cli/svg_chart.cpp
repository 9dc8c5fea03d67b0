#include "cli/svg_chart.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace isocast::cli {
namespace {

std::string fmt(const char* f, double a) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, a);
  return buf;
}

std::string escape(const std::string& s) {
  std::string r;
  for (char c : s) {
    if (c == '<') r += "&lt;";
    else if (c == '>') r += "&gt;";
    else if (c == '&') r += "&amp;";
    else r += c;
  }
  return r;
}

bool usable(double x, double y) { return x > 0 && y > 0 && std::isfinite(x) && std::isfinite(y); }

}  // namespace

std::string chart_to_svg(const Chart& chart, int width, int height) {
  const double left = 80, right = 200, top = 40, bottom = 60;
  double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
  for (const auto& s : chart.series)
    for (size_t i = 0; i < s.x.size(); ++i)
      if (usable(s.x[i], s.y[i])) {
        x0 = std::min(x0, s.x[i]); x1 = std::max(x1, s.x[i]);
        y0 = std::min(y0, s.y[i]); y1 = std::max(y1, s.y[i]);
      }
  if (!(x0 <= x1)) { x0 = 1; x1 = 10; y0 = 1; y1 = 10; }
  // Whole decades on both axes.
  const double lx0 = std::floor(std::log10(x0)), lx1 = std::max(lx0 + 1, std::ceil(std::log10(x1)));
  const double ly0 = std::floor(std::log10(y0)), ly1 = std::max(ly0 + 1, std::ceil(std::log10(y1)));
  const double pw = width - left - right, ph = height - top - bottom;
  auto px = [&](double x) { return left + (std::log10(x) - lx0) / (lx1 - lx0) * pw; };
  auto py = [&](double y) { return top + (ly1 - std::log10(y)) / (ly1 - ly0) * ph; };

  std::string s = "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(width) +
                  "\" height=\"" + std::to_string(height) + "\" font-family=\"sans-serif\" font-size=\"12\">\n";
  s += "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n";
  s += "<text x=\"" + fmt("%.0f", left) + "\" y=\"24\" font-size=\"15\">" + escape(chart.title) + "</text>\n";
  // Grid lines and decade labels.
  for (double d = lx0; d <= lx1 + 1e-9; d += 1) {
    const double x = left + (d - lx0) / (lx1 - lx0) * pw;
    s += "<line x1=\"" + fmt("%.1f", x) + "\" y1=\"" + fmt("%.1f", top) + "\" x2=\"" + fmt("%.1f", x) +
         "\" y2=\"" + fmt("%.1f", top + ph) + "\" stroke=\"#ddd\"/>\n";
    s += "<text x=\"" + fmt("%.1f", x) + "\" y=\"" + fmt("%.1f", top + ph + 18) +
         "\" text-anchor=\"middle\">" + fmt("%g", std::pow(10.0, d)) + "</text>\n";
  }
  for (double d = ly0; d <= ly1 + 1e-9; d += 1) {
    const double y = top + (ly1 - d) / (ly1 - ly0) * ph;
    s += "<line x1=\"" + fmt("%.1f", left) + "\" y1=\"" + fmt("%.1f", y) + "\" x2=\"" + fmt("%.1f", left + pw) +
         "\" y2=\"" + fmt("%.1f", y) + "\" stroke=\"#ddd\"/>\n";
    s += "<text x=\"" + fmt("%.1f", left - 8) + "\" y=\"" + fmt("%.1f", y + 4) +
         "\" text-anchor=\"end\">" + fmt("%g", std::pow(10.0, d)) + "</text>\n";
  }
  s += "<rect x=\"" + fmt("%.1f", left) + "\" y=\"" + fmt("%.1f", top) + "\" width=\"" + fmt("%.1f", pw) +
       "\" height=\"" + fmt("%.1f", ph) + "\" fill=\"none\" stroke=\"black\"/>\n";
  s += "<text x=\"" + fmt("%.1f", left + pw / 2) + "\" y=\"" + fmt("%.1f", height - 16.0) +
       "\" text-anchor=\"middle\">" + escape(chart.x_label) + "</text>\n";
  s += "<text transform=\"translate(18," + fmt("%.1f", top + ph / 2) +
       ") rotate(-90)\" text-anchor=\"middle\">" + escape(chart.y_label) + "</text>\n";
  // Curves, markers, labels and the legend.
  int legend = 0;
  for (const auto& ser : chart.series) {
    std::string pts;
    for (size_t i = 0; i < ser.x.size(); ++i)
      if (usable(ser.x[i], ser.y[i])) pts += fmt("%.1f", px(ser.x[i])) + "," + fmt("%.1f", py(ser.y[i])) + " ";
    if (pts.empty()) continue;
    s += "<polyline fill=\"none\" stroke=\"" + ser.color + "\" stroke-width=\"2\"" +
         std::string(ser.dashed ? " stroke-dasharray=\"6,4\"" : "") + " points=\"" + pts + "\"/>\n";
    for (size_t i = 0; i < ser.x.size(); ++i) {
      if (!usable(ser.x[i], ser.y[i])) continue;
      s += "<circle cx=\"" + fmt("%.1f", px(ser.x[i])) + "\" cy=\"" + fmt("%.1f", py(ser.y[i])) +
           "\" r=\"3.5\" fill=\"" + ser.color + "\"/>\n";
      if (i < ser.labels.size() && !ser.labels[i].empty())
        s += "<text x=\"" + fmt("%.1f", px(ser.x[i]) + 6) + "\" y=\"" + fmt("%.1f", py(ser.y[i]) - 6) +
             "\" font-size=\"10\" fill=\"" + ser.color + "\">" + escape(ser.labels[i]) + "</text>\n";
    }
    const double ly = top + 10 + 20 * legend++;
    s += "<line x1=\"" + fmt("%.1f", left + pw + 12) + "\" y1=\"" + fmt("%.1f", ly) + "\" x2=\"" +
         fmt("%.1f", left + pw + 36) + "\" y2=\"" + fmt("%.1f", ly) + "\" stroke=\"" + ser.color +
         "\" stroke-width=\"2\"" + std::string(ser.dashed ? " stroke-dasharray=\"6,4\"" : "") + "/>\n";
    s += "<text x=\"" + fmt("%.1f", left + pw + 42) + "\" y=\"" + fmt("%.1f", ly + 4) + "\">" +
         escape(ser.name) + "</text>\n";
  }
  s += "</svg>\n";
  return s;
}

}  // namespace isocast::cli
