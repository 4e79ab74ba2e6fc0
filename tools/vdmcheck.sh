#!/usr/bin/env bash
# Check FMI 2.0 FMUs (or modelDescription.xml files) with VDMCheck2 (INTO-CPS), a formal
# VDM-SL model of the FMI 2.0 static semantics: a second opinion beside `fmpy validate`.
#
#   tools/vdmcheck.sh MODEL.fmu [MORE.fmu | modelDescription.xml ...]
#
# Prints VDMCheck2's findings for each file; exits 0 when every file has "No errors found",
# 1 when any has errors, 2 when the tool could not be fetched or run.
#
# Needs java (17 works) and mvn. The first run fetches org.into-cps.vdmcheck.fmi2:vdmcheck2
# and its dependencies from Maven Central into ~/.m2 and lays them out as the tool's release
# zip does (VDMCheck2 starts a second JVM that expects vdmj.jar, annotations.jar,
# xsd2vdm.jar, fmuReader.jar, fmi2schema/ and the VDM-SL models beside its own jar), in
# ${VDMCHECK_HOME:-$HOME/.cache/vdmcheck2-$VERSION}. Later runs reuse that folder.
# Its findings link to sections of the FMI 3.0 documents (the tool's default); the rule names
# (validInitialUnknowns, ...) are those of FMI 2.0.
set -euo pipefail

VERSION="${VDMCHECK_VERSION:-1.1.3}"
HOME_DIR="${VDMCHECK_HOME:-$HOME/.cache/vdmcheck2-$VERSION}"

if [ $# -eq 0 ]; then
    echo "usage: $0 MODEL.fmu|modelDescription.xml ..." >&2
    exit 2
fi
for tool in java mvn unzip; do
    if ! command -v "$tool" >/dev/null; then
        echo "vdmcheck: $tool is not installed" >&2
        exit 2
    fi
done

install() {
    local work jar
    work="$(mktemp -d)"
    trap 'rm -rf "$work"' RETURN
    cat >"$work/pom.xml" <<EOF
<project xmlns="http://maven.apache.org/POM/4.0.0">
  <modelVersion>4.0.0</modelVersion>
  <groupId>local.vdmcheck</groupId>
  <artifactId>vdmcheck-runner</artifactId>
  <version>0</version>
  <dependencies>
    <dependency>
      <groupId>org.into-cps.vdmcheck.fmi2</groupId>
      <artifactId>vdmcheck2</artifactId>
      <version>$VERSION</version>
    </dependency>
  </dependencies>
</project>
EOF
    if ! mvn -B -q -f "$work/pom.xml" dependency:build-classpath \
            -Dmdep.outputFile="$work/classpath.txt" >"$work/mvn.log" 2>&1; then
        cat "$work/mvn.log" >&2
        echo "vdmcheck: could not fetch vdmcheck2 $VERSION with mvn" >&2
        return 2
    fi
    mkdir -p "$work/dist"
    # Each jar of the class path under the name VDMCheck2 looks for.
    { tr ':' '\n' <"$work/classpath.txt"; echo; } | while read -r jar; do
        case "$(basename "$jar")" in
            vdmcheck2-*.jar) cp "$jar" "$work/dist/vdmcheck2.jar"
                             (cd "$work/dist" && unzip -q -o vdmcheck2.jar 'fmi2schema/*') ;;
            vdmj-*.jar) cp "$jar" "$work/dist/vdmj.jar" ;;
            annotations-*.jar) cp "$jar" "$work/dist/annotations.jar" ;;
            xsd2vdm-*.jar) cp "$jar" "$work/dist/xsd2vdm.jar" ;;
            fmuReader-*.jar) cp "$jar" "$work/dist/fmuReader.jar" ;;
            static-model-*.jar) (cd "$work/dist" && unzip -q -o "$jar" 'fmi2-static-model/*') ;;
            rule-model-*.jar) (cd "$work/dist" && unzip -q -o "$jar" 'fmi2-rule-model/*') ;;
        esac
    done
    for needed in vdmcheck2.jar vdmj.jar annotations.jar xsd2vdm.jar fmuReader.jar \
                  fmi2schema fmi2-static-model fmi2-rule-model; do
        if [ ! -e "$work/dist/$needed" ]; then
            echo "vdmcheck: vdmcheck2 $VERSION from Maven lacks $needed" >&2
            return 2
        fi
    done
    mkdir -p "$(dirname "$HOME_DIR")"
    rm -rf "$HOME_DIR.partial"
    mv "$work/dist" "$HOME_DIR.partial"
    mv "$HOME_DIR.partial" "$HOME_DIR"
}

if [ ! -f "$HOME_DIR/vdmcheck2.jar" ]; then
    install || exit 2
fi

status=0
for file in "$@"; do
    echo "== $file"
    if [ ! -f "$file" ]; then
        echo "vdmcheck: no such file: $file" >&2
        status=2
        continue
    fi
    # VDMCheck2 exits non-zero when it finds errors; keep going over the other files.
    if ! java -jar "$HOME_DIR/vdmcheck2.jar" "$(realpath "$file")"; then
        [ "$status" -eq 2 ] || status=1
    fi
done
exit "$status"
