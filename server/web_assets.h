// The web viewer's static files, embedded at build time (embed_web.cmake).
#pragma once

#include <cstddef>
#include <vector>

namespace isocast::server {

struct WebAsset {
  const char* name;  // file name under server/web/, e.g. "index.html"
  const char* mime;
  const unsigned char* data;
  std::size_t size;
};

const std::vector<WebAsset>& web_assets();

}  // namespace isocast::server
