// Applying the source's credentials (server/config.h SourceAuth) to a client.
#pragma once

#include <httplib.h>

#include "server/config.h"

namespace isocast::server {

inline void authorise(httplib::Client& cli, const SourceAuth& auth) {
  if (!auth.token.empty()) cli.set_bearer_token_auth(auth.token.c_str());
  else if (!auth.user.empty()) cli.set_basic_auth(auth.user.c_str(), auth.password.c_str());
}

}  // namespace isocast::server
