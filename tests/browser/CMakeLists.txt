# SPDX-License-Identifier: GPL-3.0-or-later
# Real-browser tests of the operator console (label: browser): Debian's chromium driven by puppeteer-core
# (tests/browser/package.json; `npm ci` by tools/install-deps.sh, nothing downloaded at build or test
# time) against a lithoscand with the simulated confocal. Skipped (77) without node, chromium or
# puppeteer-core. Screenshots go to <build>/browser-screenshots.
find_program(LITHOSCAN_NODE node)
if(LITHOSCAN_NODE)
  add_test(NAME console_in_a_real_browser
    COMMAND "${LITHOSCAN_NODE}" "${CMAKE_CURRENT_SOURCE_DIR}/console.test.mjs"
            --lithoscand "$<TARGET_FILE:lithoscand>" --out "${CMAKE_BINARY_DIR}/browser-screenshots")
else()
  add_test(NAME console_in_a_real_browser COMMAND sh -c "echo 'SKIP: needs node (Debian package nodejs)'; exit 77")
endif()
set_tests_properties(console_in_a_real_browser PROPERTIES LABELS browser SKIP_RETURN_CODE 77 TIMEOUT 240)
